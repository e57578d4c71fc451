"""Joint sets, limbs, body parts and conversions between them.

The project's internal joint set is Panoptic-15 (``PANOPTIC15``); every reader
converts 2D detections to it, and the root is its ``mid_hip`` (index 2).
Conversions take arrays ``(*, J_src, C)`` whose last channel, when ``C`` is 3
for 2D (x, y, score) or 4 for 3D (x, y, z, score), is a confidence; synthesized
joints (neck, mid-hip) get the mean position and the *minimum* confidence of
their parents, as the authors' pseudo-label pipeline does.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class JointSet:
    """A named skeleton: joint names, bones (pairs of indices) and the root index."""

    name: str
    joints: tuple[str, ...]
    limbs: tuple[tuple[int, int], ...]
    root: int | None = None

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def index(self, joint: str) -> int:
        return self.joints.index(joint)


PANOPTIC15 = JointSet(
    name="panoptic15",
    joints=("neck", "nose", "mid_hip", "l_shoulder", "l_elbow", "l_wrist", "l_hip", "l_knee", "l_ankle",
            "r_shoulder", "r_elbow", "r_wrist", "r_hip", "r_knee", "r_ankle"),
    limbs=((0, 1), (0, 2), (0, 3), (3, 4), (4, 5), (2, 6), (6, 7), (7, 8),
           (0, 9), (9, 10), (10, 11), (2, 12), (12, 13), (13, 14)),
    root=2,
)

COCO17 = JointSet(
    name="coco17",
    joints=("nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
            "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle"),
    limbs=((15, 13), (13, 11), (16, 14), (14, 12), (11, 12), (5, 11), (6, 12), (5, 6), (5, 7), (6, 8),
           (7, 9), (8, 10), (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6)),
    root=None,
)

BODY25 = JointSet(
    name="body25",
    joints=("nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "mid_hip",
            "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear",
            "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel"),
    # the 26 OpenPose BODY25 part-affinity pairs, in PAF order
    limbs=tuple(zip((1, 9, 10, 8, 8, 12, 13, 1, 2, 3, 2, 1, 5, 6, 5, 1, 0, 0, 15, 16, 14, 19, 14, 11, 22, 11),
                    (8, 10, 11, 9, 12, 13, 14, 2, 3, 4, 17, 5, 6, 7, 18, 0, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24))),
    root=8,
)

SHELF14 = JointSet(
    name="shelf14",
    joints=("r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "r_wrist", "r_elbow", "r_shoulder",
            "l_shoulder", "l_elbow", "l_wrist", "bottom_head", "top_head"),
    limbs=((0, 1), (1, 2), (3, 4), (4, 5), (6, 7), (7, 8), (9, 10), (10, 11), (12, 13), (2, 3), (8, 12), (9, 12)),
    root=None,
)

JOINT_SETS = {js.name: js for js in (PANOPTIC15, COCO17, BODY25, SHELF14)}

# Stage II person-part hypergraph groups over Panoptic-15 (release: JOINT_PART_IDS["panoptic"]).
PANOPTIC15_PARTS: dict[str, tuple[int, ...]] = {
    "torso": (0, 2),
    "head": (1,),
    "left_arm": (3, 4, 5),
    "right_arm": (9, 10, 11),
    "left_leg": (6, 7, 8),
    "right_leg": (12, 13, 14),
}

# The face keypoints Panoptic-15 drops, in COCO-17 order (COCO indices 0..4). Readers of detectors that
# have them (BODY25, COCO-17) carry them in ``ViewDetections.face`` so that the standard Shelf/Campus
# head conversion (VoxelPose: nose, mid-ear, mid-shoulder) can be used.
FACE5 = JointSet(name="face5", joints=("nose", "l_eye", "r_eye", "l_ear", "r_ear"), limbs=(), root=None)
FACE5_EARS = (3, 4)  # indices of l_ear, r_ear in FACE5
# FACE5 index -> source index
_BODY25_TO_FACE5 = (0, 16, 15, 18, 17)
_COCO17_TO_FACE5 = (0, 1, 2, 3, 4)

# Panoptic-15 index -> BODY25 index (every Panoptic-15 joint exists in BODY25).
_BODY25_TO_P15 = (1, 0, 8, 5, 6, 7, 12, 13, 14, 2, 3, 4, 9, 10, 11)
# Panoptic-15 index -> COCO-17 index, or a pair whose mean is taken.
_COCO17_TO_P15: tuple[int | tuple[int, int], ...] = (
    (5, 6), 0, (11, 12), 5, 7, 9, 11, 13, 15, 6, 8, 10, 12, 14, 16)


def get_joint_set(name: str) -> JointSet:
    """The joint set called ``name``; an unknown name lists the valid ones."""
    try:
        return JOINT_SETS[name]
    except KeyError:
        raise DisposeInputError(f"unknown joint format '{name}'", field="joint_set",
                                fix=f"use one of {sorted(JOINT_SETS)}") from None


def _gather(src: np.ndarray, table) -> np.ndarray:
    out = []
    for entry in table:
        if isinstance(entry, tuple):
            a, b = src[..., entry[0], :], src[..., entry[1], :]
            mean = (a + b) / 2
            mean[..., -1] = np.minimum(a[..., -1], b[..., -1])
            # a synthesized joint exists only where both parents exist
            missing = (a[..., -1] <= 0) | (b[..., -1] <= 0)
            mean[missing] = 0
            out.append(mean)
        else:
            out.append(src[..., entry, :])
    return np.stack(out, axis=-2)


def _keypoint_array(poses, js: JointSet) -> np.ndarray:
    """``poses`` as a float (*, J, C) array of ``js``'s J joints with C >= 3 (coordinates, then the score);
    an empty input (a camera without detections: ``[]``) is a (0, J, 3) array."""
    fix = f"pass an (N, {js.num_joints}, 3) array of (x px, y px, score) per detection ({js.name} order)"
    try:
        arr = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as e:  # ragged lists, strings
        raise DisposeInputError(f"{js.name} keypoints are not a numeric array ({e})", field="keypoints",
                                fix=fix) from None
    if arr.size == 0 and arr.ndim < 3:
        return np.zeros((0, js.num_joints, 3))
    if arr.ndim < 2 or arr.shape[-2] != js.num_joints:
        raise DisposeInputError(f"{js.name} poses must have {js.num_joints} joints, got shape {arr.shape}",
                                field="keypoints", fix=fix)
    if arr.shape[-1] < 3:
        raise DisposeInputError(f"{js.name} keypoints have {arr.shape[-1]} values per joint (shape {arr.shape}): "
                                "no score channel", field="keypoints",
                                fix="append each joint's score as the last value, e.g. np.concatenate([kp, "
                                    "np.ones(kp.shape[:-1] + (1,))], -1) for keypoints without scores")
    return arr


def to_panoptic15(poses: np.ndarray, joint_set: str) -> np.ndarray:
    """Convert ``(*, J, C)`` poses (C >= 3: coordinates, confidence in the last channel) to Panoptic-15
    ``(*, 15, C)``; an empty input (``[]``) gives (0, 15, 3).

    Supported sources: ``panoptic15``, ``coco17``, ``body25``.
    """
    js = get_joint_set(joint_set)
    poses = _keypoint_array(poses, js)
    if js.name == "panoptic15":
        return poses.copy()
    if js.name == "body25":
        return poses[..., list(_BODY25_TO_P15), :].copy()
    if js.name == "coco17":
        return _gather(poses, _COCO17_TO_P15)
    raise DisposeInputError(f"no conversion from {joint_set} to panoptic15", field="joint_set",
                            fix="use panoptic15, coco17 or body25 detections")


def to_face5(poses: np.ndarray, joint_set: str) -> np.ndarray | None:
    """The face keypoints (*, 5, C) in :data:`FACE5` order of ``(*, J, C)`` poses, or None.

    ``body25`` and ``coco17`` have them; ``panoptic15`` has no eyes or ears (None).
    """
    js = get_joint_set(joint_set)
    poses = _keypoint_array(poses, js)
    table = {"body25": _BODY25_TO_FACE5, "coco17": _COCO17_TO_FACE5}.get(js.name)
    return None if table is None else poses[..., list(table), :].copy()
