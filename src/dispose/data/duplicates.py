"""Duplicate detections of one person in one view (a 2D detector without non-maximum suppression).

Two detections of a view are duplicates when they share at least ``min_common_joints`` joints
(score > 0 in both, gross outliers left out: :func:`inlier_joints`) whose mean distance is under
``max_mean_distance`` times the diagonal of the larger one's 2D box. Association solvers take every
detection for a person of its own, so duplicates become extra people or break the cross-view matching;
:func:`without_duplicates` keeps the highest-scoring detection of each group and zeroes the others'
scores, leaving every row in place (detection indices of the association stay valid).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from dispose.data.frames import Frame, check_frame


# ours: a joint farther than this many times the detection's median joint distance from its median point is a
# gross error (a joint on a far limb or outside the image) and left out of the test; an upright person's
# wrists, head and ankles lie within ~3x (one joint 5000 px off made neighbours "duplicates" through the box)
OUTLIER_RADIUS_RATIO = 4.0


def _row_median(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N,) median of each row of ``values`` (N, J) over its ``mask`` entries (0 for an empty row); a sort,
    not ``np.nanmedian`` (10x slower on these small arrays)."""
    ordered = np.sort(np.where(mask, values, np.inf), axis=1)
    n = mask.sum(1)
    last = np.maximum(n - 1, 0)  # the row's last masked position after the sort
    lo = last // 2
    pick = np.take_along_axis(ordered, np.stack([lo, last - lo], 1), axis=1)  # the middle one or two
    return np.where(n > 0, pick.mean(1), 0.0)


def inlier_joints(poses: np.ndarray) -> np.ndarray:
    """(N, J) bool: the joints of detections (N, J, 3) (px, score) with score > 0 that lie within
    :data:`OUTLIER_RADIUS_RATIO` x the median joint distance of the detection's median point."""
    seen = poses[..., 2] > 0
    centre = np.stack([_row_median(poses[..., c], seen) for c in (0, 1)], axis=-1)  # (N, 2)
    r = np.linalg.norm(poses[..., :2] - centre[:, None], axis=-1)  # (N, J)
    typical = _row_median(r, seen)
    return seen & (r <= OUTLIER_RADIUS_RATIO * np.maximum(typical, 1.0)[:, None])


@dataclass(frozen=True)
class DuplicateConfig:
    """Attributes:
        enabled: ignore duplicates (ours; False keeps every detection, as the release).
        max_mean_distance: mean joint distance over the larger box diagonal below which two
            detections are one person (ours: 0.03; two different people side by side are ~0.2 apart).
        min_common_joints: joints both must have for the test (ours).
    """

    enabled: bool = True
    max_mean_distance: float = 0.03
    min_common_joints: int = 8


def duplicate_mask(poses: np.ndarray, cfg: DuplicateConfig = DuplicateConfig()) -> np.ndarray:
    """(N,) bool: detections of one view (N, J, 3) (px, score) that duplicate a higher-scoring one."""
    N = poses.shape[0]
    drop = np.zeros(N, dtype=bool)
    if N < 2:
        return drop
    seen = inlier_joints(poses)  # (N, J): gross outliers inflate neither the box nor the distance
    xy = poses[..., :2]
    lo = np.where(seen[..., None], xy, np.inf).min(1)
    hi = np.where(seen[..., None], xy, -np.inf).max(1)
    diag = np.where(seen.any(1), np.linalg.norm(hi - lo, axis=1), 0.0)  # (N,)
    common = seen[:, None] & seen[None]  # (N, N, J)
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)  # (N, N, J)
    n = common.sum(-1)
    mean = np.where(n > 0, (dist * common).sum(-1) / np.maximum(n, 1), np.inf)
    scale = np.maximum(diag[:, None], diag[None])
    same = (n >= cfg.min_common_joints) & (mean < cfg.max_mean_distance * scale)
    score = np.where(seen, poses[..., 2], 0.0).sum(1)
    for i in np.argsort(-score, kind="stable"):  # the best of each group survives
        if drop[i]:
            continue
        dup = same[i] & ~drop
        dup[i] = False
        drop |= dup
    return drop


def without_duplicates(frame: Frame, cfg: DuplicateConfig = DuplicateConfig()) -> Frame:
    """``frame`` with the scores of duplicate detections set to 0 (rows kept); the same object when none.

    Warns (one text per call site) how many were found, so a detector without NMS is noticed.
    Something else than one :class:`Frame` is refused (:func:`~dispose.data.frames.check_frame`).
    """
    check_frame(frame)
    if not cfg.enabled:
        return frame
    views, found, first = [], 0, None
    for name, view in zip(frame.cameras.names, frame.views):
        drop = duplicate_mask(np.asarray(view.poses), cfg)
        if drop.any():
            found += int(drop.sum())
            first = name if first is None else first
            poses = np.array(view.poses, copy=True)
            poses[drop, :, 2] = 0.0
            face = None if view.face is None else np.array(view.face, copy=True)
            if face is not None:
                face[drop, :, 2] = 0.0
            view = replace(view, poses=poses, face=face)
        views.append(view)
    if not found:
        return frame
    # the camera named is the first one of the frame with duplicates: at most one text per camera, not per frame
    warnings.warn(f"camera '{first}' (and maybe others) holds duplicate detections of one person (a 2D detector "
                  "without non-maximum suppression?); each duplicate is ignored, its best-scoring detection kept "
                  "(PipelineConfig.duplicates)", stacklevel=3)
    return replace(frame, views=tuple(views))


__all__ = ["DuplicateConfig", "duplicate_mask", "without_duplicates"]
