"""2D root candidates per view: the nodes of the Stage I hypergraph.

Two sources:

- :func:`heatmap_peaks` finds peaks of the root channel of per-view heatmaps
  ``(V, H, W)``: a ``k x k`` max-pool non-maximum suppression, the top-K peaks
  per view, a confidence threshold, and optional sub-pixel refinement.
  The release keeps *integer* heatmap peaks (``refine="none"``, default); the
  paper says soft-argmax (``refine="soft_argmax"``). ``refine="quadratic"`` is a
  log-Gaussian Taylor step (exact for a Gaussian blob), offered as a third
  choice; it is in neither.
- :func:`candidates_from_detections` takes the root joint (mid-hip) of every
  per-person 2D detection, with the detection's whole pose. A detection without it
  gets the hips' midpoint, or (ours) with only one hip the point half a hip width
  towards the other side, the hip width estimated from the shoulders
  (:func:`detection_roots`).

Pixel convention: ``(x, y)`` with the origin at the centre of the top-left
pixel (OpenCV). Heatmap pixel ``(i, j)`` has coordinate ``(j, i)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from dispose.checks import check_choice, check_shape
from dispose.data.frames import ViewDetections
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError

REFINE_MODES = ("none", "soft_argmax", "quadratic")
# ours: |l_hip - r_hip| / |l_shoulder - r_shoulder|, median over the 87 persons of the Panoptic
# 160906_band1 ground-truth bank (mean 0.630, std 0.036; the two lines' median cosine 0.996)
HIP_SHOULDER_RATIO = 0.63
HIPS = (PANOPTIC15.index("l_hip"), PANOPTIC15.index("r_hip"))  # (left, right)
SHOULDERS = (PANOPTIC15.index("l_shoulder"), PANOPTIC15.index("r_shoulder"))  # (left, right), the hips' order


@dataclass(frozen=True)
class CandidateConfig:
    """Peak extraction on the root heatmap channel.

    Attributes:
        nms_kernel: odd max-pool window of the NMS (a peak equals its local max).
        top_k: peaks kept per view.
        threshold: a peak is valid when its value is strictly above this.
        refine: ``"none"`` (integer peaks), ``"soft_argmax"`` (centroid of the
            heatmap minus its largest value on the border of a ``(2r+1)^2`` window) or
            ``"quadratic"`` (Newton step on the log heatmap, 3x3 finite differences).
        refine_radius: window radius r of ``"soft_argmax"``, heatmap px.
        stride: network-input px per heatmap px.
        centre_aligned: False maps heatmap x to input ``x * stride`` (release);
            True maps pixel centres to pixel centres, ``(x + 0.5) * stride - 0.5``.
    """

    nms_kernel: int = 5  # release: src/utils/method.py, 5x5 max-pool NMS
    top_k: int = 10  # release: max_num_people
    threshold: float = 0.2  # release: conf_threshold (0.15 for MM-OR, configs/dataset/mm_or.yaml)
    refine: str = "none"  # release: integer peaks; paper Sec. 3.1: soft-argmax
    refine_radius: int = 3  # ours: soft-argmax window radius (bias < 0.02 px for sigma 1.5-3 px blobs)
    stride: float = 4.0  # release: ResNet-50 SimpleBaseline output stride
    centre_aligned: bool = False  # release: x_input = x_heatmap * stride

    def __post_init__(self):
        check_choice(self.refine, REFINE_MODES, "refine", "refine mode")
        if self.nms_kernel < 1 or self.nms_kernel % 2 == 0:
            raise DisposeInputError(f"nms_kernel must be odd and >= 1, got {self.nms_kernel}",
                                    field="nms_kernel", fix="use 5 (release)")
        if self.top_k < 1:
            raise DisposeInputError(f"top_k must be >= 1, got {self.top_k}", field="top_k", fix="use 10")
        if self.refine_radius < 1:
            raise DisposeInputError(f"refine_radius must be >= 1, got {self.refine_radius}",
                                    field="refine_radius", fix="use 3")


class RootCandidates(NamedTuple):
    """Top-K root peaks of every view (K = min(top_k, H*W)).

    Attributes:
        xy_heatmap: (V, K, 2) heatmap px; 0 for invalid slots.
        xy_image: (V, K, 2) original-image px; 0 for invalid slots.
        score: (V, K) peak value; 0 for invalid slots.
        valid: (V, K) bool, value above the threshold. Valid slots come first
            (peaks are sorted by decreasing score).
        heatmap_size: (W, H) of the heatmaps.
    """

    xy_heatmap: torch.Tensor
    xy_image: torch.Tensor
    score: torch.Tensor
    valid: torch.Tensor
    heatmap_size: tuple[int, int]


def nms_peaks(heatmaps: torch.Tensor, kernel: int) -> torch.Tensor:
    """(V, H, W) heatmaps with every non-local-maximum set to 0 (max-pool NMS)."""
    pooled = F.max_pool2d(heatmaps[:, None], kernel, stride=1, padding=kernel // 2)[:, 0]
    return torch.where(heatmaps == pooled, heatmaps, torch.zeros_like(heatmaps))


def _window_offsets(heatmaps: torch.Tensor, iy: torch.Tensor, ix: torch.Tensor, radius: int) -> torch.Tensor:
    """Soft-argmax offsets (V, K, 2) around integer peaks.

    The centroid of ``max(h - b, 0)`` over the ``(2r+1)^2`` window, where ``b`` is the
    largest value on the window's border: the positive part is then a blob that lies
    wholly inside the window, so truncation does not pull the centroid toward the
    integer peak (plain windowed centroids are biased by up to ~0.2 px).
    """
    V, H, W = heatmaps.shape
    d = torch.arange(-radius, radius + 1, device=heatmaps.device)
    yy = (iy[..., None, None] + d[:, None]).clamp(0, H - 1)  # (V, K, 2r+1, 1)
    xx = (ix[..., None, None] + d[None, :]).clamp(0, W - 1)  # (V, K, 1, 2r+1)
    inside = ((iy[..., None, None] + d[:, None]) == yy) & ((ix[..., None, None] + d[None, :]) == xx)
    flat = heatmaps.reshape(V, 1, H * W).expand(V, iy.shape[1], H * W)
    idx = (yy * W + xx).reshape(V, iy.shape[1], -1)
    win = torch.gather(flat, 2, idx).reshape(inside.shape)  # (V, K, 2r+1, 2r+1)
    ring = (d[:, None].abs() == radius) | (d[None, :].abs() == radius)  # (2r+1, 2r+1) window border
    on_ring = inside & ring
    neg = torch.full_like(win, -torch.inf)
    low = torch.where(on_ring, win, neg).amax(dim=(-1, -2), keepdim=True)
    low_in = torch.where(inside, -win, neg).amax(dim=(-1, -2), keepdim=True).neg()  # window min
    low = torch.where(on_ring.any(dim=(-1, -2), keepdim=True), low, low_in)
    w = torch.where(inside, (win - low).clamp_min(0), torch.zeros_like(win))
    total = w.sum(dim=(-1, -2)).clamp_min(torch.finfo(w.dtype).tiny)
    dx = (w * d[None, :].to(w.dtype)).sum(dim=(-1, -2)) / total
    dy = (w * d[:, None].to(w.dtype)).sum(dim=(-1, -2)) / total
    return torch.stack([dx, dy], -1)


def _quadratic_offsets(heatmaps: torch.Tensor, iy: torch.Tensor, ix: torch.Tensor) -> torch.Tensor:
    """Newton step on log(h) with 3x3 finite differences, (V, K, 2), clamped to +-0.5 px."""
    V, H, W = heatmaps.shape
    tiny = torch.finfo(heatmaps.dtype).tiny
    logh = heatmaps.clamp_min(tiny).log().reshape(V, -1)

    def at(dy: int, dx: int) -> torch.Tensor:
        y = (iy + dy).clamp(0, H - 1)
        x = (ix + dx).clamp(0, W - 1)
        return torch.gather(logh, 1, y * W + x)

    c = at(0, 0)
    gx = 0.5 * (at(0, 1) - at(0, -1))
    gy = 0.5 * (at(1, 0) - at(-1, 0))
    hxx = at(0, 1) - 2 * c + at(0, -1)
    hyy = at(1, 0) - 2 * c + at(-1, 0)
    hxy = 0.25 * (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1))
    det = hxx * hyy - hxy * hxy
    ok = (det > 0) & (hxx < 0)  # a proper local maximum of log h
    safe = torch.where(ok, det, torch.ones_like(det))
    ox = -(hyy * gx - hxy * gy) / safe
    oy = -(hxx * gy - hxy * gx) / safe
    off = torch.stack([ox, oy], -1)
    return torch.where(ok[..., None], off, torch.zeros_like(off)).clamp(-0.5, 0.5)


def heatmap_to_image(xy_heatmap: torch.Tensor, cfg: CandidateConfig,
                     input_to_image: torch.Tensor | None = None) -> torch.Tensor:
    """Heatmap px (V, K, 2) -> original-image px (V, K, 2).

    Args:
        xy_heatmap: (V, K, 2) heatmap px.
        cfg: gives the stride and the pixel-centre convention.
        input_to_image: optional (V, 2, 3) affine from network-input px to original-image
            px (the inverse of the crop/resize affine); None means input = image.
    """
    if cfg.centre_aligned:
        xy = (xy_heatmap + 0.5) * cfg.stride - 0.5
    else:
        xy = xy_heatmap * cfg.stride
    if input_to_image is None:
        return xy
    check_shape(input_to_image, "V 2 3", {"V": xy.shape[0]}, "input_to_image")
    A = input_to_image.to(xy.dtype)
    return torch.einsum("vij,vkj->vki", A[:, :, :2], xy) + A[:, None, :, 2]


def heatmap_peaks(heatmaps: torch.Tensor, cfg: CandidateConfig = CandidateConfig(),
                  input_to_image: torch.Tensor | None = None) -> RootCandidates:
    """Top-K NMS peaks of the root heatmap channel of every view.

    Args:
        heatmaps: (V, H, W) root-joint heatmaps (e.g. channel 2 of Panoptic-15 heatmaps).
        cfg: NMS window, K, threshold, refinement, stride.
        input_to_image: optional (V, 2, 3) affine network-input px -> original px.

    Returns:
        :class:`RootCandidates`; invalid slots have coordinates and score 0 (as the release).

    >>> h = torch.zeros(1, 9, 9); h[0, 4, 6] = 1.0
    >>> c = heatmap_peaks(h, CandidateConfig(top_k=2))
    >>> c.xy_heatmap[0, 0].tolist(), c.valid[0].tolist()
    ([6.0, 4.0], [True, False])
    """
    check_shape(heatmaps, "V H W", None, "heatmaps")
    if not torch.is_floating_point(heatmaps):
        raise DisposeInputError(f"heatmaps must be floating point, got {heatmaps.dtype}", field="heatmaps",
                                fix="convert with .float()")
    V, H, W = heatmaps.shape
    K = min(cfg.top_k, H * W)
    peaks = nms_peaks(heatmaps, cfg.nms_kernel).reshape(V, H * W)
    score, idx = peaks.topk(K, dim=1)  # (V, K), sorted descending
    iy, ix = idx // W, idx % W
    xy = torch.stack([ix, iy], -1).to(heatmaps.dtype)
    if cfg.refine == "soft_argmax":
        xy = xy + _window_offsets(heatmaps, iy, ix, cfg.refine_radius)
    elif cfg.refine == "quadratic":
        xy = xy + _quadratic_offsets(heatmaps, iy, ix)
    valid = score > cfg.threshold
    zero = torch.zeros_like(xy)
    xy = torch.where(valid[..., None], xy, zero)
    xy_img = torch.where(valid[..., None], heatmap_to_image(xy, cfg, input_to_image), zero)
    score = torch.where(valid, score, torch.zeros_like(score))
    return RootCandidates(xy, xy_img, score, valid, (W, H))


class DetectionCandidates(NamedTuple):
    """Root candidates taken from per-person 2D detections, one entry per view.

    Attributes:
        xy: per view (N_v, 2) root px (original image).
        score: per view (N_v,) root confidence.
        pose: per view (N_v, J, 3) the detection's full pose ``(x_px, y_px, score)``.
        index: per view (N_v,) long, the detection's row in ``ViewDetections.poses``.
    """

    xy: tuple[torch.Tensor, ...]
    score: tuple[torch.Tensor, ...]
    pose: tuple[torch.Tensor, ...]
    index: tuple[torch.Tensor, ...]

    @property
    def num_nodes(self) -> tuple[int, ...]:
        return tuple(int(s.shape[0]) for s in self.score)


def single_hip_roots(points: np.ndarray, valid: np.ndarray, has_root: np.ndarray,
                     hips: tuple[int, int] = HIPS, shoulders: tuple[int, int] = SHOULDERS,
                     hip_shoulder_ratio: float = HIP_SHOULDER_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """The hips' midpoint of the people with no root, exactly one hip and both shoulders.

    ``hip + 0.5 * ratio * (other shoulder - same-side shoulder)``: a person's hip and shoulder lines
    are nearly parallel, with lengths in the ratio ``hip_shoulder_ratio``, in 3D and so in an image.

    Args:
        points: (N, J, D) joints in any space (2D px or 3D mm). valid: (N, J) bool.
        has_root: (N,) bool, people whose root is known already (left out).
        hips / shoulders: (left, right) joint indices.

    Returns:
        (N, D) estimates (zeros where not estimated) and the (N,) bool mask of the estimated people.
    """
    est = np.zeros((points.shape[0], points.shape[-1]))
    done = np.zeros(points.shape[0], dtype=bool)
    both_shoulders = valid[:, shoulders[0]] & valid[:, shoulders[1]]
    for hip, other_hip, same, other in ((hips[0], hips[1], shoulders[0], shoulders[1]),
                                        (hips[1], hips[0], shoulders[1], shoulders[0])):
        one = ~has_root & valid[:, hip] & ~valid[:, other_hip] & both_shoulders
        est[one] = points[one, hip] + 0.5 * hip_shoulder_ratio * (points[one, other] - points[one, same])
        done |= one
    return est, done


def detection_roots(poses: np.ndarray, root_joint: int, hip_joints: tuple[int, int] | None,
                    shoulder_joints: tuple[int, int] | None = None,
                    hip_shoulder_ratio: float = HIP_SHOULDER_RATIO) -> np.ndarray:
    """(N, 3) root ``(x, y, score)`` of (N, J, 3) detections (px, score 0 = missing).

    A missing root (score 0) with both hips present becomes the hips' mean position
    with the *minimum* hip score (the convention of :mod:`dispose.data.skeletons`).
    With ``shoulder_joints`` (left, right; ours), a missing root with ONE hip and both
    shoulders becomes ``hip + 0.5 * hip_shoulder_ratio * (other shoulder - same-side
    shoulder)``: the hip and shoulder lines of a person are nearly parallel in 3D, so
    their images are too, with the length ratio of the two widths. Its score is the
    minimum of the three joints' scores.
    """
    root = poses[:, root_joint, :].astype(np.float64, copy=True)
    if hip_joints is None or poses.shape[0] == 0:
        return root
    a, b = poses[:, hip_joints[0]], poses[:, hip_joints[1]]
    fill = (root[:, 2] <= 0) & (a[:, 2] > 0) & (b[:, 2] > 0)
    root[fill, :2] = 0.5 * (a[fill, :2] + b[fill, :2])
    root[fill, 2] = np.minimum(a[fill, 2], b[fill, 2])
    if shoulder_joints is None:
        return root
    est, one = single_hip_roots(poses[..., :2], poses[..., 2] > 0, root[:, 2] > 0, hip_joints, shoulder_joints,
                                hip_shoulder_ratio)
    root[one, :2] = est[one]
    # the one present hip's score (the absent one is 0) and the shoulders'
    root[one, 2] = np.minimum(np.maximum(a[one, 2], b[one, 2]),
                              np.minimum(poses[one, shoulder_joints[0], 2], poses[one, shoulder_joints[1], 2]))
    return root


def candidates_from_detections(views: Sequence[ViewDetections], root_joint: int = PANOPTIC15.root,
                               min_score: float = 0.0,
                               hip_joints: tuple[int, int] | None = HIPS,
                               dtype: torch.dtype = torch.float64,
                               shoulder_joints: tuple[int, int] | None = None,
                               hip_shoulder_ratio: float = HIP_SHOULDER_RATIO) -> DetectionCandidates:
    """Root candidates of every view from its per-person detections.

    Args:
        views: V :class:`ViewDetections` with Panoptic-15 ``poses`` (N_v, 15, 3).
        root_joint: the root's joint index (Panoptic-15 ``mid_hip`` = 2).
        min_score: a detection is kept when its root score is strictly above this.
        hip_joints: (left, right) hip indices used when the root is missing; None disables.
        dtype: floating dtype of the returned tensors.
        shoulder_joints / hip_shoulder_ratio: the single-hip estimate of :func:`detection_roots`
            (None: a detection with one hip and no root is no candidate, as the release).

    Returns:
        :class:`DetectionCandidates`, detections in their original order.
    """
    xy, score, pose, index = [], [], [], []
    for v, view in enumerate(views):
        p = np.asarray(view.poses, dtype=np.float64)
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[1] <= max(root_joint, *(hip_joints or (0,)),
                                                                   *(shoulder_joints or (0,))):
            raise DisposeInputError(f"view {v} poses have shape {p.shape}, expected (N, 15, 3)",
                                    field="ViewDetections.poses", fix="convert detections with to_panoptic15")
        if not np.isfinite(p).all():
            raise DisposeInputError(f"view {v} poses contain NaN/inf", field="ViewDetections.poses",
                                    fix="mark missing joints with score 0 instead of NaN")
        root = detection_roots(p, root_joint, hip_joints, shoulder_joints, hip_shoulder_ratio)
        keep = np.nonzero(root[:, 2] > min_score)[0]
        xy.append(torch.as_tensor(root[keep, :2], dtype=dtype))
        score.append(torch.as_tensor(root[keep, 2], dtype=dtype))
        pose.append(torch.as_tensor(p[keep], dtype=dtype))
        index.append(torch.as_tensor(keep, dtype=torch.long))
    return DetectionCandidates(tuple(xy), tuple(score), tuple(pose), tuple(index))
