"""Anatomical plausibility filter for triangulated Panoptic-15 skeletons.

Each bone of :data:`PANOPTIC15_BONES` whose two joints are visible (confidence >=
``min_conf``) gets a z-score ``|length - mean| / (std * std_scale)``; a bone is
*implausible* when it exceeds ``sigma_threshold`` (3.5, release ``PrepareConfig``; the
release's own ``SKELETON_INFO`` table is not available, ours is below).

- **Rejection by bones** (like MvPose, which drops a pose when >= 3 of its 8 limb bones
  fall outside [0.1, 0.7] m): a skeleton with ``>= max_implausible_limbs`` implausible
  *limb* bones (upper arms, forearms, thighs, shanks) in its initial triangulation is rejected.
- **Repair**: otherwise, for every implausible bone one endpoint is blamed - the one in more
  implausible bones, ties broken by lower confidence. Blamed joints are first re-triangulated
  by the optional ``retriangulate`` callable (e.g. without their worst view, see
  :func:`dispose.solvers.pose_triangulation.retriangulate_without_worst_view`); joints still
  in implausible bones are then invalidated (position and confidence set to 0), one blamed
  joint per bad bone per round, until no implausible bone remains.
- **Rejection by visibility**: skeletons with fewer than ``min_visible_joints`` (12, the
  release's training ``min_visible_joints``) visible joints after repair are rejected.

Legend: P people, J = 15 joints, B bones. World mm.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from dispose.checks import Range, check_integer, check_real
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError

Retriangulate = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class Bone(NamedTuple):
    """A Panoptic-15 bone with its adult length prior (mm)."""

    name: str
    a: int
    b: int
    mean_mm: float
    std_mm: float
    is_limb: bool


# Means: adult segment lengths from the stature ratios of Drillis & Contini (1966) as tabulated by
# Winter, "Biomechanics and Motor Control of Human Movement" (4th ed., Fig. 4.1), at a stature of
# 1.70 m, moved towards keypoint-detector joint centres (shoulders/hips as COCO keypoints, neck =
# mean of the shoulders, mid-hip = mean of the hips, as the COCO -> Panoptic-15 conversion).
# Stds: sqrt((6% of the mean, adult stature spread)^2 + (30 mm, triangulation noise of a bone)^2),
# rounded; the head and pelvis bones, which depend most on the joint definition, get more.
PANOPTIC15_BONES: tuple[Bone, ...] = (
    Bone("neck-nose", 0, 1, 160.0, 45.0, False),  # 0.10 H (shoulder height 0.818 H to nose ~0.92 H)
    Bone("neck-mid_hip", 0, 2, 490.0, 60.0, False),  # 0.288 H (shoulder 0.818 H - hip joint 0.530 H)
    Bone("neck-l_shoulder", 0, 3, 180.0, 35.0, False),  # half of the shoulder-joint width (~0.21 H)
    Bone("l_upper_arm", 3, 4, 300.0, 35.0, True),  # 0.186 H = 316 mm (acromion-based, joint centre shorter)
    Bone("l_forearm", 4, 5, 250.0, 35.0, True),  # 0.146 H = 248 mm
    Bone("mid_hip-l_hip", 2, 6, 110.0, 35.0, False),  # half the hip-joint width (~0.13 H)
    Bone("l_thigh", 6, 7, 420.0, 40.0, True),  # 0.245 H = 417 mm
    Bone("l_shank", 7, 8, 415.0, 40.0, True),  # 0.246 H = 418 mm (knee 0.285 H - ankle 0.039 H)
    Bone("neck-r_shoulder", 0, 9, 180.0, 35.0, False),
    Bone("r_upper_arm", 9, 10, 300.0, 35.0, True),
    Bone("r_forearm", 10, 11, 250.0, 35.0, True),
    Bone("mid_hip-r_hip", 2, 12, 110.0, 35.0, False),
    Bone("r_thigh", 12, 13, 420.0, 40.0, True),
    Bone("r_shank", 13, 14, 415.0, 40.0, True),
)
assert tuple((b.a, b.b) for b in PANOPTIC15_BONES) == PANOPTIC15.limbs


@dataclass(frozen=True)
class AnatomyConfig:
    """Parameters of :func:`filter_skeletons`."""

    sigma_threshold: float = 3.5  # release PrepareConfig: bone-length z-score threshold (inferred use)
    min_conf: float = 0.3  # release PrepareConfig: joints below are invisible, not checked
    std_scale: float = 1.0  # ours: inflate the table's stds (MvPose inflates its table x2 / x16)
    max_implausible_limbs: int = 3  # mvpose: reject if >= 3 of the 8 limb bones are implausible
    min_visible_joints: int = 12  # release: min_visible_joints 12 (training keeps such persons)

    def __post_init__(self) -> None:
        positive = Range(0.0, low_open=True)
        check_real(self.sigma_threshold, "sigma_threshold", positive, "use the release's 3.5")
        check_real(self.std_scale, "std_scale", positive, "use 1 (the table's stds as they are)")
        check_real(self.min_conf, "min_conf", Range(0.0, 1.0), "use the release's 0.3")
        check_integer(self.max_implausible_limbs, "max_implausible_limbs", 0, None, "use mvpose's 3")
        check_integer(self.min_visible_joints, "min_visible_joints", 0, None, "use the release's 12")


@dataclass(frozen=True)
class AnatomyReport:
    """What :func:`filter_skeletons` did, per person (P,).

    Attributes:
        implausible_bones: bones implausible in the input.
        implausible_limbs: of those, limb bones.
        repaired: joints that the ``retriangulate`` step made plausible.
        invalidated: joints set to confidence 0.
        rejected_bones: rejected for too many implausible limb bones.
        rejected_visibility: rejected for too few visible joints after repair.
    """

    implausible_bones: np.ndarray
    implausible_limbs: np.ndarray
    repaired: np.ndarray
    invalidated: np.ndarray
    rejected_bones: np.ndarray
    rejected_visibility: np.ndarray


def bone_zscores(poses: np.ndarray, conf: np.ndarray, cfg: AnatomyConfig) -> tuple[np.ndarray, np.ndarray]:
    """(P, B) bone z-scores and (P, B) bool "both endpoints visible"."""
    a = np.array([b.a for b in PANOPTIC15_BONES])
    b = np.array([b.b for b in PANOPTIC15_BONES])
    mean = np.array([x.mean_mm for x in PANOPTIC15_BONES])
    std = np.array([x.std_mm for x in PANOPTIC15_BONES]) * cfg.std_scale
    length = np.linalg.norm(poses[:, a] - poses[:, b], axis=-1)
    visible = conf >= cfg.min_conf
    return np.abs(length - mean) / std, visible[:, a] & visible[:, b]


def _implausible(poses: np.ndarray, conf: np.ndarray, cfg: AnatomyConfig) -> np.ndarray:
    z, checked = bone_zscores(poses, conf, cfg)
    return (z > cfg.sigma_threshold) & checked


def blame_joints(bad: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """(P, J) bool: for each implausible bone (P, B), the endpoint in more bad bones (tie: lower conf)."""
    a = np.array([b.a for b in PANOPTIC15_BONES])
    b = np.array([b.b for b in PANOPTIC15_BONES])
    P, J = conf.shape
    count = np.zeros((P, J), dtype=np.int64)
    np.add.at(count, (slice(None), a), bad.astype(np.int64))
    np.add.at(count, (slice(None), b), bad.astype(np.int64))
    pick_a = (count[:, a] > count[:, b]) | ((count[:, a] == count[:, b]) & (conf[:, a] < conf[:, b]))
    blamed = np.zeros((P, J), dtype=bool)
    rows, bones = np.nonzero(bad)
    blamed[rows, np.where(pick_a[rows, bones], a[bones], b[bones])] = True
    return blamed


def filter_skeletons(poses: np.ndarray, conf: np.ndarray, cfg: AnatomyConfig = AnatomyConfig(),
                     retriangulate: Retriangulate | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, AnatomyReport]:
    """Repair or reject anatomically implausible skeletons.

    Args:
        poses: (P, 15, 3) world mm, Panoptic-15.
        conf: (P, 15) joint confidences (0 = missing; a joint with a NaN / inf value is missing too).
        cfg: thresholds.
        retriangulate: optional ``joints (P, 15) bool -> (poses (P, 15, 3), conf (P, 15))``
            giving new values for the flagged joints (other entries are ignored).

    Returns:
        poses (P, 15, 3), conf (P, 15) after repair (invalid joints zeroed), keep_mask (P,) bool,
        and an :class:`AnatomyReport`.
    """
    poses = np.array(poses, dtype=np.float64)
    conf = np.array(conf, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (PANOPTIC15.num_joints, 3) or conf.shape != poses.shape[:2]:
        raise DisposeInputError(f"poses {poses.shape} / conf {conf.shape} are not (P, 15, 3) / (P, 15)",
                                field="poses", fix="pass Panoptic-15 3D poses and their joint confidences")
    unseen = ~(np.isfinite(poses).all(-1) & np.isfinite(conf))  # a NaN / inf joint is a missing one
    poses[unseen], conf[unseen] = 0.0, 0.0
    limb = np.array([b.is_limb for b in PANOPTIC15_BONES])
    bad = _implausible(poses, conf, cfg)
    n_bad, n_bad_limbs = bad.sum(1), (bad & limb).sum(1)
    repaired = np.zeros(len(poses), dtype=np.int64)
    if retriangulate is not None and bad.any():
        blamed = blame_joints(bad, conf)
        new_poses, new_conf = retriangulate(blamed)
        cand_poses = np.where(blamed[..., None], new_poses, poses)
        cand_conf = np.where(blamed, new_conf, conf)
        # accept a re-triangulated joint when it takes part in no implausible bone any more
        bad_new = _implausible(cand_poses, cand_conf, cfg)
        in_bad = np.zeros_like(blamed)
        for i, bone in enumerate(PANOPTIC15_BONES):
            in_bad[:, bone.a] |= bad_new[:, i]
            in_bad[:, bone.b] |= bad_new[:, i]
        accept = blamed & ~in_bad & (cand_conf >= cfg.min_conf)
        poses = np.where(accept[..., None], cand_poses, poses)
        conf = np.where(accept, cand_conf, conf)
        repaired = accept.sum(1)
    invalid_before = conf < cfg.min_conf
    for _ in range(PANOPTIC15.num_joints):
        bad = _implausible(poses, conf, cfg)
        if not bad.any():
            break
        blamed = blame_joints(bad, conf)
        poses[blamed] = 0.0
        conf[blamed] = 0.0
    invalidated = ((conf < cfg.min_conf) & ~invalid_before).sum(1)
    rejected_bones = n_bad_limbs >= cfg.max_implausible_limbs
    rejected_vis = (conf >= cfg.min_conf).sum(1) < cfg.min_visible_joints
    keep = ~rejected_bones & ~rejected_vis
    report = AnatomyReport(implausible_bones=n_bad, implausible_limbs=n_bad_limbs, repaired=repaired,
                           invalidated=invalidated, rejected_bones=rejected_bones, rejected_visibility=rejected_vis)
    return poses, conf, keep, report
