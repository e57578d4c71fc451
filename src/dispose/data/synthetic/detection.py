"""A 2D detector model: turn ground-truth 3D people into per-view Panoptic-15 detections.

Used for synthetic scenes and to simulate detections on real calibrations with
real ground truth. For each view and person, in this order:

1. project the joints (with the cameras' distortion); joints behind the camera
   or not visible in the ground truth are never detected;
2. ``size`` = the larger side of the 2D box of the projected joints;
3. Gaussian pixel noise, std ``pixel_sigma_ratio * size * joint_sigma_scale[j]``
   per axis, plus ``pixel_sigma_px``;
4. outliers: with ``outlier_prob`` a joint jumps ``U(outlier_shift) * size`` px
   in a random direction (its score stays normal, as real outliers do);
5. truncation: joints outside the image (after noise) are dropped;
6. occlusion: joints of a person that fall inside the 2D box (scaled by
   ``occlusion_box_scale``) of a person nearer to the camera are dropped with
   ``occlusion_drop_prob``, else their score is multiplied by ``occlusion_score_factor``;
7. random misses: joints with ``joint_miss_prob``; a joint gets a low score
   ``U(low_score_range)`` with ``low_score_prob``;
8. people with fewer than ``min_visible_joints`` joints left, and people missed
   with ``person_miss_prob``, are not reported;
9. false positives: ``Poisson(false_positive_rate)`` per view, each a random
   procedural person drawn orthographically in that camera's orientation,
   ``U(false_positive_height)`` of the image height tall, its root uniform in the
   image, scores as below with base ``U(false_positive_score)``; ``person_id`` -1;
10. the detections of a view are shuffled (detectors report no identity).

Scores of real joints are ``clip(base + N(0, score_std), score_min, 1)`` with one
``base ~ U(score_base)`` per person and view. A missing joint is ``(0, 0, 0)``.
``person_ids`` holds the index of each detection's person in the given ground
truth (not its ``ids``), -1 for false positives. All randomness comes from the
given numpy Generator; every per-joint draw is made whatever the configuration,
so changing one noise level leaves the other draws unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dispose.data.frames import ViewDetections
from dispose.data.synthetic.placement import yaw_matrices
from dispose.data.synthetic.poses import MID_HIP, sample_local_poses
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, distort_normalized
from dispose.geometry.cameras import MIN_DEPTH_MM

NUM_JOINTS = 15

# Relative localisation spread per Panoptic-15 joint: the COCO keypoint OKS sigmas
# divided by the shoulders' (0.079); neck = shoulders, mid-hip ~ between hips and neck.
COCO_RELATIVE_SIGMAS = (1.0, 0.5, 1.2, 1.0, 0.9, 0.8, 1.35, 1.1, 1.1, 1.0, 0.9, 0.8, 1.35, 1.1, 1.1)


@dataclass(frozen=True)
class DetectionNoiseConfig:
    """Parameters of the detector model (see the module docstring for the order of effects).

    Defaults mimic an off-the-shelf top-down detector on ~1000 px images: a few px of
    noise for a 400 px tall person, a few percent of missed joints and people, one
    false positive every ten views.

    Attributes:
        pixel_sigma_ratio: per-axis noise std as a fraction of the person's 2D size.
        pixel_sigma_px: extra per-axis noise std in pixels.
        joint_sigma_scale: per-joint multiplier of the relative noise (15 values).
        outlier_prob: probability that a joint is an outlier.
        outlier_shift: range of an outlier's displacement, as a fraction of the 2D size.
        truncate: drop joints outside the image (False keeps them, for oracles).
        border_margin_px: a joint must be this far inside the image border.
        occlusion_drop_prob: probability of dropping a joint inside a nearer person's box.
        occlusion_score_factor: score multiplier of an occluded joint that is kept.
        occlusion_box_scale: the occluder's 2D box is scaled by this about its centre.
        joint_miss_prob: probability of a randomly missed joint.
        low_score_prob: probability of a joint with a low score.
        low_score_range: range of such low scores.
        person_miss_prob: probability that a person is missed in a view.
        min_visible_joints: people with fewer detected joints are not reported.
        score_base: range of the per-person, per-view base score.
        score_std: per-joint score std around the base.
        score_min: smallest score of a detected joint.
        false_positive_rate: mean number of false-positive people per view.
        false_positive_height: range of their height, as a fraction of the image height.
        false_positive_score: range of their per-person base score.
        shuffle: shuffle the detections of each view.
    """

    pixel_sigma_ratio: float = 0.015
    pixel_sigma_px: float = 0.0
    joint_sigma_scale: tuple[float, ...] = COCO_RELATIVE_SIGMAS
    outlier_prob: float = 0.01
    outlier_shift: tuple[float, float] = (0.1, 0.5)
    truncate: bool = True
    border_margin_px: float = 0.0
    occlusion_drop_prob: float = 0.3
    occlusion_score_factor: float = 0.5
    occlusion_box_scale: float = 0.8
    joint_miss_prob: float = 0.02
    low_score_prob: float = 0.05
    low_score_range: tuple[float, float] = (0.05, 0.3)
    person_miss_prob: float = 0.02
    min_visible_joints: int = 5
    score_base: tuple[float, float] = (0.6, 0.95)
    score_std: float = 0.08
    score_min: float = 0.01
    false_positive_rate: float = 0.1
    false_positive_height: tuple[float, float] = (0.15, 0.6)
    false_positive_score: tuple[float, float] = (0.15, 0.6)
    shuffle: bool = True

    def __post_init__(self) -> None:
        if len(self.joint_sigma_scale) != NUM_JOINTS:
            raise DisposeInputError(f"joint_sigma_scale needs {NUM_JOINTS} values, got {len(self.joint_sigma_scale)}",
                                    field="joint_sigma_scale", fix="give one multiplier per Panoptic-15 joint")
        probs = ("outlier_prob", "occlusion_drop_prob", "joint_miss_prob", "low_score_prob", "person_miss_prob")
        for name in probs:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise DisposeInputError(f"{name} must be in [0, 1], got {getattr(self, name)}", field=name,
                                        fix="use a probability")
        if self.pixel_sigma_ratio < 0 or self.pixel_sigma_px < 0 or self.false_positive_rate < 0:
            raise DisposeInputError("noise levels and rates must be >= 0", field="pixel_sigma_ratio",
                                    fix="use non-negative values")

    @staticmethod
    def clean() -> "DetectionNoiseConfig":
        """No noise, misses, occlusion, outliers or false positives; scores 1; truncation kept."""
        return DetectionNoiseConfig(pixel_sigma_ratio=0.0, pixel_sigma_px=0.0, outlier_prob=0.0,
                                    occlusion_drop_prob=0.0, occlusion_score_factor=1.0, joint_miss_prob=0.0,
                                    low_score_prob=0.0, person_miss_prob=0.0, min_visible_joints=1,
                                    score_base=(1.0, 1.0), score_std=0.0, false_positive_rate=0.0)


def project_np(cameras: Cameras, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Cameras.project` in numpy: (*, 3) mm -> uv (V, *, 2) px, depth (V, *) mm.

    Small batches are much faster than batched torch matmuls here; the distortion
    is the geometry layer's own :func:`~dispose.geometry.distort_normalized`.
    """
    R = cameras.R.detach().cpu().double().numpy()
    t = cameras.t.detach().cpu().double().numpy()
    K = cameras.K.detach().cpu().double().numpy()
    dist = cameras.dist.detach().cpu().double().numpy()
    flat = points.reshape(-1, 3)
    x_cam = np.einsum("vij,pj->vpi", R, flat) + t[:, None, :]
    depth = x_cam[..., 2]
    z = np.where(np.abs(depth) < MIN_DEPTH_MM, MIN_DEPTH_MM, depth)
    xy = x_cam[..., :2] / z[..., None]
    if np.any(dist):
        xy = distort_normalized(torch.from_numpy(xy), torch.from_numpy(dist)[:, None, :]).numpy()
    uv = np.einsum("vij,vpj->vpi", K[:, :2, :2], xy) + K[:, None, :2, 2]
    V = R.shape[0]
    return uv.reshape(V, *points.shape[:-1], 2), depth.reshape(V, *points.shape[:-1])


def _boxes(uv: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (V, P, 2) of the valid joints' boxes (inf/-inf where none)."""
    lo = np.where(valid[..., None], uv, np.inf).min(axis=2)
    hi = np.where(valid[..., None], uv, -np.inf).max(axis=2)
    return lo, hi


def _occluded(uv: np.ndarray, depth: np.ndarray, valid: np.ndarray, box_scale: float) -> np.ndarray:
    """(V, P, J) True where a joint lies inside the scaled 2D box of a nearer person."""
    V, P = valid.shape[:2]
    lo, hi = _boxes(uv, valid)
    has_box = valid.sum(axis=2) >= 2
    center, half = (lo + hi) / 2, (hi - lo) / 2 * box_scale
    lo = np.where(has_box[..., None], center - half, np.inf)
    hi = np.where(has_box[..., None], center + half, -np.inf)
    person_depth = np.where(valid, depth, 0.0).sum(axis=2) / np.maximum(valid.sum(axis=2), 1)
    person_depth = np.where(has_box, person_depth, np.inf)
    nearer = person_depth[:, :, None] < person_depth[:, None, :]  # (V, a, b): a nearer than b
    nearer &= ~np.eye(P, dtype=bool)[None]
    inside = ((uv[:, :, :, None, :] >= lo[:, None, None, :, :]) &
              (uv[:, :, :, None, :] <= hi[:, None, None, :, :])).all(axis=-1)  # (V, b, J, a)
    return (inside & nearer.transpose(0, 2, 1)[:, :, None, :]).any(axis=-1)


def _scores(rng: np.random.Generator, shape: tuple[int, ...], base: tuple[float, float], cfg) -> np.ndarray:
    """(V, P, J) per-joint scores around a per-(view, person) base."""
    b = rng.uniform(base[0], base[1], size=shape[:2])
    return np.clip(b[..., None] + cfg.score_std * rng.standard_normal(shape), cfg.score_min, 1.0)


def _inside(uv: np.ndarray, size_wh: np.ndarray, margin: float) -> np.ndarray:
    """(V, ...) True where pixels (V, ..., 2) lie in image ``size_wh`` (V, 2) (W, H), ``margin`` px inside."""
    s = size_wh.reshape(size_wh.shape[0], *([1] * (uv.ndim - 2)), 2)
    return ((uv >= -0.5 + margin) & (uv <= s - 0.5 - margin)).all(axis=-1)


def _false_positives(rng: np.random.Generator, cameras: Cameras, size_wh: np.ndarray,
                     cfg: DetectionNoiseConfig) -> list[np.ndarray]:
    """Per view, (n_v, 15, 3) false-positive skeletons (px, score)."""
    V = cameras.num_views
    counts = rng.poisson(cfg.false_positive_rate, size=V) if cfg.false_positive_rate > 0 else np.zeros(V, int)
    total = int(counts.sum())
    if total == 0:
        return [np.zeros((0, NUM_JOINTS, 3)) for _ in range(V)]
    view = np.repeat(np.arange(V), counts)
    local = sample_local_poses(rng, total)
    local = np.einsum("nij,nkj->nki", yaw_matrices(rng.uniform(0, 2 * np.pi, size=total)), local)
    R = cameras.R.detach().cpu().double().numpy()[view]
    xy = np.einsum("nij,nkj->nki", R, local - local[:, MID_HIP:MID_HIP + 1])[..., :2]  # orthographic, px-like axes
    extent = np.maximum(xy[..., 1].max(axis=1) - xy[..., 1].min(axis=1), 1.0)
    height_px = rng.uniform(*cfg.false_positive_height, size=total) * size_wh[view, 1]
    root_px = rng.uniform(0.0, 1.0, size=(total, 2)) * size_wh[view]
    uv = xy * (height_px / extent)[:, None, None] + root_px[:, None, :]
    score = _scores(rng, (1, total, NUM_JOINTS), cfg.false_positive_score, cfg)[0]
    keep = _inside(uv, size_wh[view], cfg.border_margin_px) if cfg.truncate else np.ones_like(score, bool)
    det = np.concatenate([uv, score[..., None]], axis=-1) * keep[..., None]
    det = det[keep.sum(axis=1) >= cfg.min_visible_joints]
    view = view[keep.sum(axis=1) >= cfg.min_visible_joints]
    return [det[view == v] for v in range(V)]


def synthesize_detections(cameras: Cameras, poses_mm: np.ndarray, visible: np.ndarray | None = None,
                          cfg: DetectionNoiseConfig = DetectionNoiseConfig(),
                          rng: np.random.Generator | None = None) -> tuple[ViewDetections, ...]:
    """Simulated Panoptic-15 detections of ground-truth people in every view.

    Args:
        cameras: V cameras.
        poses_mm: (P, 15, 3) ground-truth world poses in mm (P may be 0).
        visible: (P, 15) bool ground-truth visibility (default: all finite joints).
        cfg: the detector model.
        rng: random source (default: seed 0).

    Returns:
        V :class:`ViewDetections` with poses (N_v, 15, 3) ``(x_px, y_px, score)`` and
        person_ids (N_v,) (index into ``poses_mm``; -1 = false positive).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    poses = np.asarray(poses_mm, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise DisposeInputError(f"poses must have shape (P, 15, 3), got {poses.shape}", field="poses_mm",
                                fix="pass Panoptic-15 ground truth in world mm")
    finite = np.isfinite(poses).all(axis=-1)
    vis = finite if visible is None else np.asarray(visible, dtype=bool)
    if vis.shape != poses.shape[:2]:
        raise DisposeInputError(f"visible must have shape {poses.shape[:2]}, got {vis.shape}", field="visible",
                                fix="pass one flag per person and joint")
    vis = vis & finite
    V, P = cameras.num_views, poses.shape[0]
    size_wh = cameras.image_size.detach().cpu().double().numpy()
    uv, depth = project_np(cameras, np.where(finite[..., None], poses, 0.0))  # (V, P, J, 2), (V, P, J)
    valid = vis[None] & (depth > MIN_DEPTH_MM) & np.isfinite(uv).all(axis=-1)
    lo, hi = _boxes(uv, valid)
    size = np.where(valid.sum(axis=2) >= 2, (hi - lo).max(axis=-1), 0.0)  # (V, P)

    shape = (V, P, NUM_JOINTS)
    sigma = cfg.pixel_sigma_ratio * size[..., None] * np.asarray(cfg.joint_sigma_scale) + cfg.pixel_sigma_px
    det = uv + sigma[..., None] * rng.standard_normal((*shape, 2))
    is_outlier = rng.random(shape) < cfg.outlier_prob
    angle = rng.uniform(0.0, 2 * np.pi, size=shape)
    shift = rng.uniform(*cfg.outlier_shift, size=shape) * size[..., None]
    det += (is_outlier * shift)[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)

    kept = valid.copy()
    if cfg.truncate:
        kept &= _inside(det, size_wh, cfg.border_margin_px)
    occluded = _occluded(uv, depth, valid, cfg.occlusion_box_scale) & kept
    kept &= ~(occluded & (rng.random(shape) < cfg.occlusion_drop_prob))
    kept &= ~(rng.random(shape) < cfg.joint_miss_prob)
    score = _scores(rng, shape, cfg.score_base, cfg)
    low = rng.random(shape) < cfg.low_score_prob
    score = np.where(low, rng.uniform(*cfg.low_score_range, size=shape), score)
    score = np.where(occluded, np.maximum(score * cfg.occlusion_score_factor, cfg.score_min), score)
    reported = (kept.sum(axis=2) >= cfg.min_visible_joints) & ~(rng.random((V, P)) < cfg.person_miss_prob)
    out = np.concatenate([det, score[..., None]], axis=-1) * kept[..., None]  # (V, P, J, 3)

    fps = _false_positives(rng, cameras, size_wh, cfg)
    views = []
    for v in range(V):
        ids = np.flatnonzero(reported[v])
        rows = np.concatenate([out[v, ids], fps[v]], axis=0)
        pid = np.concatenate([ids, np.full(fps[v].shape[0], -1)]).astype(np.int64)
        if cfg.shuffle:
            order = rng.permutation(rows.shape[0])
            rows, pid = rows[order], pid[order]
        views.append(ViewDetections(poses=rows, source_joint_set="panoptic15", person_ids=pid))
    return tuple(views)
