"""Bilinear point sampling of feature maps through one ``embedding_bag`` (pure PyTorch).

Shared by the deformable attention of Stage I node features and of the Stage II decoder
(:class:`~dispose.assignment.node_features.ProjectiveDeformableAttention`): a map is laid
out once (:func:`prepare_point_maps`) and then sampled and pooled at many points
(:func:`sample_points`) without a per-sample tensor. Points are normalised image
coordinates in [0, 1] (x right, y down), as ``grid_sample(align_corners=False)`` at
``2 p - 1``; pixels outside the map read zeros.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

# Bilinear interpolation reads the 4 neighbouring pixels of a point.
_CORNERS = ((0, 0), (1, 0), (0, 1), (1, 1))


class PointMaps(NamedTuple):
    """A feature map prepared for point sampling (built once, read by every decoder layer).

    rows: (N*H*W, C + 1) the map's pixels, channels last, plus a ones channel (its samples are
        the sum of the bilinear weights, so affine maps apply to samples exactly; see
        :class:`~dispose.assignment.node_features.ProjectiveDeformableAttention`).
    num_maps, height, width: N, H, W.
    """

    rows: torch.Tensor
    num_maps: int
    height: int
    width: int


def prepare_point_maps(fmap: torch.Tensor) -> PointMaps:
    """:class:`PointMaps` of a (N, C, H, W) map (any memory format)."""
    N, C, H, W = fmap.shape
    rows = torch.cat([fmap.permute(0, 2, 3, 1), fmap.new_ones(N, H, W, 1)], -1).reshape(N * H * W, C + 1)
    return PointMaps(rows, N, H, W)


def sample_points(maps: PointMaps, points_norm: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted sums of bilinear samples: ``sum_k weights[..., k] * map(points_norm[..., k, :])``.

    Equal to ``grid_sample(align_corners=False, padding_mode="zeros")`` at ``2 * points_norm - 1``
    (pixels outside the map read zeros), pooled with ``weights``, in one ``embedding_bag`` (no
    per-sample tensor).

    Args:
        maps: N prepared maps.
        points_norm: (N, R, K, 2) normalised (x, y) in [0, 1] of K points per output row.
        weights: (N, R, K) weights of the K points.

    Returns:
        (N, R, C + 1); the last channel is ``sum_k weights * (sum of the in-map bilinear weights)``.
    """
    N, R, K, _ = points_norm.shape
    x = points_norm[..., 0] * maps.width - 0.5  # (N, R, K) pixel coordinates
    y = points_norm[..., 1] * maps.height - 0.5
    x0, y0 = x.floor(), y.floor()
    fx, fy = x - x0, y - y0
    x0, y0 = x0.long(), y0.long()
    base = (torch.arange(N, device=x.device) * (maps.height * maps.width))[:, None, None, None]
    idx, wts = [], []
    for dx, dy in _CORNERS:
        xi, yi = x0 + dx, y0 + dy
        w = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        inside = (xi >= 0) & (xi < maps.width) & (yi >= 0) & (yi < maps.height)
        idx.append(yi.clamp(0, maps.height - 1) * maps.width + xi.clamp(0, maps.width - 1))
        wts.append(torch.where(inside, w, torch.zeros_like(w)))
    idx = torch.stack(idx, -1) + base  # (N, R, K, 4)
    wts = torch.stack(wts, -1) * weights[..., None]
    out = nn.functional.embedding_bag(idx.reshape(N * R, K * 4), maps.rows,
                                      per_sample_weights=wts.reshape(N * R, K * 4).to(maps.rows.dtype), mode="sum")
    return out.reshape(N, R, -1)
