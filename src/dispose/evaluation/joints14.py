"""Conversion of predicted 3D poses to the Shelf/Campus 14-joint skeleton, for PCP.

14-joint order (``SHELF14``): 0 R-ankle, 1 R-knee, 2 R-hip, 3 L-hip, 4 L-knee,
5 L-ankle, 6 R-wrist, 7 R-elbow, 8 R-shoulder, 9 L-shoulder, 10 L-elbow,
11 L-wrist, 12 bottom-head, 13 top-head. The 12 limb joints are copied by index;
the two head joints are synthesized, and how that is done differs between
codebases (``convention``):

``"voxelpose"`` (the standard; VoxelPose ``lib/dataset/{shelf,campus}.py``).
    Let S = mid-shoulder, E = head centre, N = nose. COCO-17: E = mid-ear.
    Panoptic-15 (no ears): E = N, as SelfPose3d does. Panoptic-15 plus face keypoints
    (:func:`panoptic15_face_to_14`): E = mid-ear for people whose two ears were
    triangulated, E = N for the others.

    * Campus: bottom = (S + E) / 2, top = bottom + 2 (E - bottom).
    * Shelf: nose guess bottom1 = S + 0.5 (N - S), top1 = S + diag(0.75, 0.75, 1.5) (N - S);
      ear guess bottom0, top0 as Campus; final = 0.75 nose guess + 0.25 ear guess.

``"selfpose3d"``: SelfPose3d (``lib/dataset/campus.py``) uses the Shelf blend for
    Campus too; Shelf is as ``"voxelpose"``.

``"dispose_release"`` (Panoptic-15 only; release ``src/utils/paramUtil.py``).
    bottom = neck + 0.3 (nose - neck).

    * Campus: top = bottom + z_up * |nose - neck| * (265.5409 / 239.0994) * 0.8.
    * Shelf: face = (nose - bottom) / (|nose - bottom| + 1e-8) (the full 3D direction,
      *not* projected horizontally), dir = face + w * z_up, top = bottom + 192 mm *
      dir / (|dir| + 1e-8), with w chosen by the **GT actor id** (10, 1.5, 0.375, 0 for
      ids 0..3, 0 beyond). The top-head therefore needs ``actor_ids``.

Shapes: poses ``(*, J, 3)`` in mm, world z up; outputs ``(*, 14, 3)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dispose.checks import check_choice
from dispose.errors import DisposeInputError

# Panoptic-15 index of each of the 12 Shelf/Campus limb joints (SelfPose3d `panoptic2shelf`, release `panoptic2campus`)
PANOPTIC15_TO_14_LIMBS: tuple[int, ...] = (14, 13, 12, 6, 7, 8, 11, 10, 9, 3, 4, 5)
# COCO-17 index of each of the 12 limb joints (VoxelPose `coco2shelf` / `coco2campus`)
COCO17_TO_14_LIMBS: tuple[int, ...] = (16, 14, 12, 11, 13, 15, 10, 8, 6, 5, 7, 9)
P15_NECK, P15_NOSE, P15_L_SHOULDER, P15_R_SHOULDER = 0, 1, 3, 9  # dispose.data.skeletons.PANOPTIC15
# COCO-17 index -> Panoptic-15 index of the 12 body joints COCO shares with Panoptic-15 (shoulders .. ankles)
COCO17_BODY_FROM_P15: dict[int, int] = {5: 3, 6: 9, 7: 4, 8: 10, 9: 5, 10: 11, 11: 6, 12: 12, 13: 7, 14: 13,
                                        15: 8, 16: 14}
FACE_L_EAR, FACE_R_EAR = 3, 4  # dispose.data.skeletons.FACE5
COCO_NOSE, COCO_L_EAR, COCO_R_EAR, COCO_L_SHOULDER, COCO_R_SHOULDER = 0, 3, 4, 5, 6  # COCO17
BOTTOM_HEAD, TOP_HEAD = 12, 13  # SHELF14

CONVENTIONS = ("voxelpose", "selfpose3d", "dispose_release")
DATASETS = ("shelf", "campus")


@dataclass(frozen=True)
class HeadConstants:
    """Every constant of the head synthesis, with its source."""

    # VoxelPose shelf.py coco2shelf3D: top1 = S + (N - S) * [0.75, 0.75, 1.5]
    shelf_nose_stretch: tuple[float, float, float] = (0.75, 0.75, 1.5)
    # VoxelPose shelf.py: bottom1 = S + (N - S) * [0.5, 0.5, 0.5]
    shelf_nose_bottom_fraction: float = 0.5
    # VoxelPose shelf.py: `alpha = 0.75`, final = alpha * nose guess + (1 - alpha) * ear guess
    shelf_blend_alpha: float = 0.75
    # VoxelPose campus.py: head_top = head_bottom + (head_center - head_bottom) * 2
    campus_top_extension: float = 2.0
    # release paramUtil.py: head_bottom = neck + (nose - neck) * 0.3
    release_bottom_fraction: float = 0.3
    # release paramUtil.py: SKELETON_INFO campus bottom->top mean 265.5409 / panoptic nose->neck mean 239.0994
    release_campus_head_ratio: float = 265.5409 / 239.0994
    # release paramUtil.py convert_panoptic_to_campus: `* 0.8`
    release_campus_scale: float = 0.8
    # release paramUtil.py adjust_shelf_head_for_actor: head_len = 192.0 (SKELETON_INFO shelf head mean 192.5 mm)
    release_shelf_head_length_mm: float = 192.0
    # release paramUtil.py: W_UP_LOOKUP = [10.0, 1.5, 0.375, 0.0], indexed by GT actor id 0..3
    release_shelf_up_weights: tuple[float, ...] = (10.0, 1.5, 0.375, 0.0)
    # release paramUtil.py: `else 0.0` for actor ids beyond the table
    release_shelf_default_up_weight: float = 0.0
    # release paramUtil.py: `/ (norm + 1e-8)` in both normalisations
    release_norm_eps: float = 1e-8
    # project convention: world z up
    up_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


HEAD_CONSTANTS = HeadConstants()


def _check_poses(poses, num_joints: int, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim < 2 or poses.shape[-2:] != (num_joints, 3):
        raise DisposeInputError(f"{name} must have shape (*, {num_joints}, 3), got {poses.shape}", field=name,
                                fix=f"pass {num_joints}-joint poses with xyz in mm (drop any score channel)")
    return poses


def _assemble(limbs: np.ndarray, bottom: np.ndarray, top: np.ndarray) -> np.ndarray:
    return np.concatenate([limbs, bottom[..., None, :], top[..., None, :]], axis=-2)


def campus_head(shoulder_mid, head_center, c: HeadConstants = HEAD_CONSTANTS) -> tuple[np.ndarray, np.ndarray]:
    """VoxelPose Campus head: bottom = (S + E)/2, top = bottom + 2 (E - bottom). Arrays (*, 3)."""
    bottom = (shoulder_mid + head_center) / 2
    return bottom, bottom + (head_center - bottom) * c.campus_top_extension


def shelf_head(shoulder_mid, head_center, nose, c: HeadConstants = HEAD_CONSTANTS) -> tuple[np.ndarray, np.ndarray]:
    """VoxelPose Shelf head: 0.75 x nose-based guess + 0.25 x ear-based (Campus) guess. Arrays (*, 3)."""
    bottom0, top0 = campus_head(shoulder_mid, head_center, c)
    bottom1 = shoulder_mid + (nose - shoulder_mid) * c.shelf_nose_bottom_fraction
    top1 = shoulder_mid + (nose - shoulder_mid) * np.asarray(c.shelf_nose_stretch)
    a = c.shelf_blend_alpha
    return a * bottom1 + (1 - a) * bottom0, a * top1 + (1 - a) * top0


def _standard_head(shoulder_mid, head_center, nose, dataset: str, convention: str, c: HeadConstants):
    if dataset == "campus" and convention == "voxelpose":
        return campus_head(shoulder_mid, head_center, c)
    return shelf_head(shoulder_mid, head_center, nose, c)


class ReleaseShelfBase(NamedTuple):
    """Release Shelf conversion before the actor-specific top-head.

    Attributes:
        poses14: (*, 14, 3) with the top-head (joint 13) at the origin, as the release leaves it.
        bottom: (*, 3) bottom-head.
        face_dir: (*, 3) unit face direction (nose - bottom) / (|nose - bottom| + 1e-8).
    """

    poses14: np.ndarray
    bottom: np.ndarray
    face_dir: np.ndarray


def release_bottom_head(poses15: np.ndarray, c: HeadConstants = HEAD_CONSTANTS) -> np.ndarray:
    """(*, 3) release bottom-head = neck + 0.3 (nose - neck)."""
    neck, nose = poses15[..., P15_NECK, :], poses15[..., P15_NOSE, :]
    return neck + (nose - neck) * c.release_bottom_fraction


def release_shelf_base(poses15, c: HeadConstants = HEAD_CONSTANTS) -> ReleaseShelfBase:
    """Limbs, bottom-head and face direction of the release Shelf conversion, from (*, 15, 3) poses."""
    poses15 = _check_poses(poses15, 15, "poses15")
    bottom = release_bottom_head(poses15, c)
    face = poses15[..., P15_NOSE, :] - bottom
    face = face / (np.linalg.norm(face, axis=-1, keepdims=True) + c.release_norm_eps)
    limbs = poses15[..., list(PANOPTIC15_TO_14_LIMBS), :]
    return ReleaseShelfBase(_assemble(limbs, bottom, np.zeros_like(bottom)), bottom, face)


def release_shelf_up_weight(actor_ids, c: HeadConstants = HEAD_CONSTANTS) -> np.ndarray:
    """Vertical weight w per GT actor id (table for ids 0..3, the default beyond)."""
    ids = np.asarray(actor_ids, dtype=np.int64)
    table = np.asarray(c.release_shelf_up_weights)
    inside = (ids >= 0) & (ids < len(table))
    return np.where(inside, table[np.clip(ids, 0, len(table) - 1)], c.release_shelf_default_up_weight)


def release_shelf_top_head(bottom, face_dir, actor_ids, c: HeadConstants = HEAD_CONSTANTS) -> np.ndarray:
    """(*, 3) release Shelf top-head = bottom + 192 mm * normalised(face + w(actor) * up).

    ``actor_ids`` broadcasts against ``bottom.shape[:-1]``.
    """
    w = release_shelf_up_weight(actor_ids, c)[..., None]
    direction = face_dir + w * np.asarray(c.up_axis)
    direction = direction / (np.linalg.norm(direction, axis=-1, keepdims=True) + c.release_norm_eps)
    return bottom + direction * c.release_shelf_head_length_mm


def release_campus_top_head(poses15: np.ndarray, bottom: np.ndarray, c: HeadConstants = HEAD_CONSTANTS):
    """(*, 3) release Campus top-head: straight up by 0.8 x |nose - neck| x (265.5409 / 239.0994)."""
    neck_nose = np.linalg.norm(poses15[..., P15_NOSE, :] - poses15[..., P15_NECK, :], axis=-1, keepdims=True)
    return bottom + np.asarray(c.up_axis) * neck_nose * c.release_campus_head_ratio * c.release_campus_scale


def panoptic15_to_14(poses15, dataset: str, convention: str = "voxelpose", actor_ids=None,
                     c: HeadConstants = HEAD_CONSTANTS) -> np.ndarray:
    """Convert Panoptic-15 poses (*, 15, 3) to the Shelf/Campus 14-joint skeleton (*, 14, 3).

    Args:
        poses15: (*, 15, 3) mm, world z up, Panoptic-15 order (``PANOPTIC15``).
        dataset: ``"shelf"`` or ``"campus"``.
        convention: ``"voxelpose"`` (default), ``"selfpose3d"`` or ``"dispose_release"``.
        actor_ids: GT actor ids broadcasting against ``poses15.shape[:-2]``; required only by
            ``"dispose_release"`` on Shelf (its top-head depends on the GT actor).
    """
    check_choice(dataset, DATASETS, "dataset")
    check_choice(convention, CONVENTIONS, "head_convention")
    poses15 = _check_poses(poses15, 15, "poses15")
    if convention == "dispose_release":
        if dataset == "shelf":
            if actor_ids is None:
                raise DisposeInputError("the release Shelf top-head depends on the GT actor id", field="actor_ids",
                                        fix="pass actor_ids (0-based GT actor of each pose) or use 'voxelpose'")
            base = release_shelf_base(poses15, c)
            top = release_shelf_top_head(base.bottom, base.face_dir, actor_ids, c)
            out = base.poses14.copy()
            out[..., TOP_HEAD, :] = top
            return out
        bottom = release_bottom_head(poses15, c)
        top = release_campus_top_head(poses15, bottom, c)
        return _assemble(poses15[..., list(PANOPTIC15_TO_14_LIMBS), :], bottom, top)
    shoulder_mid = (poses15[..., P15_L_SHOULDER, :] + poses15[..., P15_R_SHOULDER, :]) / 2
    nose = poses15[..., P15_NOSE, :]
    bottom, top = _standard_head(shoulder_mid, nose, nose, dataset, convention, c)
    return _assemble(poses15[..., list(PANOPTIC15_TO_14_LIMBS), :], bottom, top)


def coco17_to_14(poses17, dataset: str, convention: str = "voxelpose", c: HeadConstants = HEAD_CONSTANTS
                 ) -> np.ndarray:
    """Convert COCO-17 poses (*, 17, 3) to the Shelf/Campus 14-joint skeleton (*, 14, 3).

    The hips are the COCO hips themselves (no synthesized pelvis); E = mid-ear.
    ``convention``: ``"voxelpose"`` (Campus formula on Campus, Shelf blend on Shelf) or
    ``"selfpose3d"`` (Shelf blend on both).
    """
    check_choice(dataset, DATASETS, "dataset")
    check_choice(convention, ("voxelpose", "selfpose3d"), "head_convention")
    poses17 = _check_poses(poses17, 17, "poses17")
    shoulder_mid = (poses17[..., COCO_L_SHOULDER, :] + poses17[..., COCO_R_SHOULDER, :]) / 2
    ear_mid = (poses17[..., COCO_L_EAR, :] + poses17[..., COCO_R_EAR, :]) / 2
    bottom, top = _standard_head(shoulder_mid, ear_mid, poses17[..., COCO_NOSE, :], dataset, convention, c)
    return _assemble(poses17[..., list(COCO17_TO_14_LIMBS), :], bottom, top)


def panoptic15_face_to_coco17(poses15, face) -> np.ndarray:
    """(*, 17, 3) COCO-17 from Panoptic-15 body joints (*, 15, 3) and FACE5 keypoints (*, 5, 3).

    The nose is the Panoptic-15 nose; eyes and ears come from ``face``.
    """
    poses15 = _check_poses(poses15, 15, "poses15")
    face = _check_poses(face, 5, "face")
    out = np.zeros(poses15.shape[:-2] + (17, 3))
    out[..., 0, :] = poses15[..., P15_NOSE, :]
    out[..., 1:5, :] = face[..., 1:5, :]
    for coco, p15 in COCO17_BODY_FROM_P15.items():
        out[..., coco, :] = poses15[..., p15, :]
    return out


def panoptic15_face_to_14(poses15, face, face_valid, dataset: str, convention: str = "voxelpose",
                          c: HeadConstants = HEAD_CONSTANTS) -> np.ndarray:
    """Panoptic-15 poses (*, 15, 3) with face keypoints (*, 5, 3) -> (*, 14, 3), standard head formulas.

    People whose two ears are valid (``face_valid`` (*, 5) bool) get the COCO-17 formula
    (:func:`coco17_to_14`: E = mid-ear, N = the Panoptic-15 nose); the others the
    Panoptic-15 one (:func:`panoptic15_to_14`: E = N). The 12 limb joints are the same either way.
    ``convention``: ``"voxelpose"`` or ``"selfpose3d"`` (the release convention ignores faces).
    """
    check_choice(convention, ("voxelpose", "selfpose3d"), "head_convention")
    poses15 = _check_poses(poses15, 15, "poses15")
    face = _check_poses(face, 5, "face")
    face_valid = np.asarray(face_valid, dtype=bool)
    if face_valid.shape != face.shape[:-1]:
        raise DisposeInputError(f"face_valid has shape {face_valid.shape}, expected {face.shape[:-1]}",
                                field="face_valid", fix="pass one flag per face keypoint")
    ears = face_valid[..., FACE_L_EAR] & face_valid[..., FACE_R_EAR]
    from_face = coco17_to_14(panoptic15_face_to_coco17(poses15, face), dataset, convention, c)
    from_nose = panoptic15_to_14(poses15, dataset, convention, None, c)
    return np.where(ears[..., None, None], from_face, from_nose)
