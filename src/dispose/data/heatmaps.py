"""Gaussian joint heatmaps from 2D keypoints (backbone targets, visualisation, tests).

Heatmap pixel ``(i, j)`` (column i, row j) sits at image pixel ``(i * stride, j * stride)``,
i.e. a keypoint at image ``(x, y)`` peaks at heatmap ``(x / stride, y / stride)`` (the
mmpose MSRA convention, sub-pixel centres). Each keypoint contributes
``score * exp(-d^2 / (2 sigma^2))`` with ``d`` in heatmap pixels; a joint's map is
the maximum over people. Keypoints with score <= 0 are skipped.

>>> import numpy as np
>>> hm = render_heatmaps(np.array([[[40.0, 20.0, 0.5]]]), image_size=(64, 48))
>>> tuple(hm.shape), round(float(hm[0, 5, 10]), 3)
((1, 12, 16), 0.5)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from dispose.errors import DisposeInputError

# Points rendered at once; bounds the (chunk, H, W) temporary.
RENDER_CHUNK = 64


@dataclass(frozen=True)
class HeatmapConfig:
    """Heatmap rendering parameters."""

    stride: int = 4  # release: backbone output stride 4 (configs/model/Backbone/ResNet.yaml)
    sigma: float = 3.0  # release: backbone heatmap target sigma, heatmap px (Heatmap_Loss)


def heatmap_size(image_size: Sequence[float], stride: int) -> tuple[int, int]:
    """``(W_hm, H_hm) = ceil((W, H) / stride)``."""
    return int(math.ceil(float(image_size[0]) / stride)), int(math.ceil(float(image_size[1]) / stride))


def _flatten(points) -> tuple[np.ndarray, np.ndarray, int]:
    """(M, 3) keypoints and (M,) joint indices from (N, J, 3) or a list of J (n_j, 3) arrays."""
    if isinstance(points, (list, tuple)):
        arrays = [np.asarray(torch.as_tensor(c).cpu(), dtype=np.float64).reshape(-1, 3) for c in points]
        J = len(arrays)
        flat = np.concatenate(arrays) if arrays else np.zeros((0, 3))
        joints = np.concatenate([np.full(len(a), j) for j, a in enumerate(arrays)]) if arrays else np.zeros(0)
    else:
        arr = np.asarray(torch.as_tensor(points).cpu(), dtype=np.float64)
        if arr.ndim != 3 or arr.shape[-1] != 3:
            raise DisposeInputError(f"points must have shape (N, J, 3) (x_px, y_px, score), got {arr.shape}",
                                    field="points", fix="pass (N, J, 3) or a list of J (n_j, 3) arrays")
        J = arr.shape[1]
        flat = arr.reshape(-1, 3)
        joints = np.tile(np.arange(J), arr.shape[0])
    if not np.isfinite(flat).all():
        raise DisposeInputError("keypoints contain NaN or inf", field="points",
                                fix="mark missing joints with score 0 instead")
    return flat, joints.astype(np.int64), J


def render_heatmaps(points, image_size: Sequence[float], stride: int | None = None, sigma: float | None = None,
                    config: HeatmapConfig = HeatmapConfig(), size: tuple[int, int] | None = None,
                    dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Render Gaussian heatmaps of one view.

    Args:
        points: (N, J, 3) ``(x_px, y_px, score)`` people, or a list of J arrays (n_j, 3) of
            per-joint candidates.
        image_size: ``(W, H)`` of the image, pixels.
        stride: image px per heatmap px (default ``config.stride``).
        sigma: Gaussian sigma in heatmap px (default ``config.sigma``).
        config: defaults for stride and sigma.
        size: ``(W_hm, H_hm)`` override (default ``ceil(image_size / stride)``).
        dtype: output dtype.

    Returns:
        (J, H_hm, W_hm) heatmaps; the peak of a keypoint equals its score.
    """
    stride = config.stride if stride is None else stride
    sigma = config.sigma if sigma is None else sigma
    if stride <= 0 or sigma <= 0:
        raise DisposeInputError(f"stride and sigma must be positive, got {stride}, {sigma}", field="stride/sigma",
                                fix="use stride >= 1 and sigma > 0")
    W, H = heatmap_size(image_size, stride) if size is None else (int(size[0]), int(size[1]))
    flat, joints, J = _flatten(points)
    keep = flat[:, 2] > 0
    flat, joints = torch.as_tensor(flat[keep], dtype=torch.float64), torch.as_tensor(joints[keep])
    out = torch.zeros(J, H, W, dtype=torch.float64)
    xs = torch.arange(W, dtype=torch.float64)
    ys = torch.arange(H, dtype=torch.float64)
    for start in range(0, flat.shape[0], RENDER_CHUNK):
        chunk, idx = flat[start:start + RENDER_CHUNK], joints[start:start + RENDER_CHUNK]
        gx = torch.exp(-((xs[None] - chunk[:, :1] / stride) ** 2) / (2 * sigma ** 2))  # (m, W)
        gy = torch.exp(-((ys[None] - chunk[:, 1:2] / stride) ** 2) / (2 * sigma ** 2))  # (m, H)
        maps = chunk[:, 2, None, None] * gy[:, :, None] * gx[:, None, :]  # (m, H, W)
        for j in idx.unique().tolist():
            out[j] = torch.maximum(out[j], maps[idx == j].amax(dim=0))
    return out.to(dtype)


def render_heatmaps_views(points_per_view: Sequence, image_size, stride: int | None = None,
                          sigma: float | None = None, config: HeatmapConfig = HeatmapConfig(),
                          dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Render V views at once: ``points_per_view[v]`` as in :func:`render_heatmaps`.

    Args:
        image_size: ``(W, H)`` shared by all views or (V, 2); all views must give the same heatmap size.

    Returns:
        (V, J, H_hm, W_hm).
    """
    V = len(points_per_view)
    if V == 0:
        raise DisposeInputError("no views", field="points_per_view", fix="pass at least one view")
    sizes = np.asarray(torch.as_tensor(image_size).cpu(), dtype=np.float64).reshape(-1, 2)
    sizes = np.repeat(sizes, V, axis=0) if sizes.shape[0] == 1 else sizes
    if sizes.shape[0] != V:
        raise DisposeInputError(f"{sizes.shape[0]} image sizes for {V} views", field="image_size",
                                fix="pass one (W, H) or one per view")
    s = config.stride if stride is None else stride
    hm_sizes = {heatmap_size(sz, s) for sz in sizes}
    if len(hm_sizes) > 1:
        raise DisposeInputError(f"views give different heatmap sizes {sorted(hm_sizes)}", field="image_size",
                                fix="render views of different sizes separately")
    maps = [render_heatmaps(p, sizes[v], stride, sigma, config, dtype=dtype) for v, p in enumerate(points_per_view)]
    if len({m.shape[0] for m in maps}) > 1:
        raise DisposeInputError("views have different joint counts", field="points_per_view",
                                fix="use the same joint set in every view")
    return torch.stack(maps)
