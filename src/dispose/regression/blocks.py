"""Building blocks of the Stage II decoder layer (release: graph_decoder.py, Sec. 6.2 of the release facts).

Small modules only; the layer's data flow lives in :mod:`dispose.regression.decoder`.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import torch
from torch import nn
from torch_geometric.nn import HypergraphConv

from dispose.assignment.node_features import ProjectiveDeformableAttention
from dispose.regression.hypergraphs import Incidence

# A logit standing in for "minus infinity" in masked softmaxes (finite, so gradients stay finite).
MASKED_LOGIT = -1e4
# Smallest normaliser of a masked softmax (all-invalid columns give zero weights).
MIN_WEIGHT_SUM = 1e-12


def masked_softmax(logits: torch.Tensor, mask: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Softmax over ``dim`` restricted to ``mask``; zero where masked or where nothing is valid."""
    w = torch.softmax(logits.masked_fill(~mask, MASKED_LOGIT), dim=dim) * mask.to(logits.dtype)
    return w / w.sum(dim, keepdim=True).clamp(min=MIN_WEIGHT_SUM)


def sinusoidal_embedding(x: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(*, dim) ``[sin, cos]`` embedding of a scalar (*) tensor (``dim`` even)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=x.device) / half)
    ang = x.to(torch.float32)[..., None] * freqs
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class HypergraphBlock(nn.Module):
    """``x + alpha * LayerNorm(HypergraphConv(x))`` with a learned ``alpha`` initialised to 0 (ReZero).

    The convolution is PyG's attention variant: ``attention_mode`` "node" normalises the
    attention over the nodes of each hyperedge, "edge" over the hyperedges of each node;
    heads are averaged (``concat=False``).
    """

    def __init__(self, d_model: int, mode: str, heads: int, dropout: float):
        super().__init__()
        if mode not in ("node", "edge"):
            raise ValueError(f"hypergraph attention mode must be 'node' or 'edge', got {mode!r}")
        self.conv = HypergraphConv(d_model, d_model, use_attention=True, attention_mode=mode, heads=heads,
                                   concat=False, dropout=dropout)
        self.norm = nn.LayerNorm(d_model)
        self.alpha = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor, graph: Incidence, edge_attr: torch.Tensor) -> torch.Tensor:
        """x: (M, d) node features; edge_attr: (E, d) hyperedge attributes -> (M, d)."""
        out = self.conv(x, graph.index, hyperedge_attr=edge_attr, num_edges=graph.num_edges)
        return x + self.alpha * self.norm(out)


class OffsetHead(nn.Module):
    """Per-node 2D offset (px) and confidence logit (release: ``OffsetNet2D``).

    ``offset = tanh(Linear(h)) * scale_px`` with ``h = LN(x) + MLP(LN(x))``;
    ``logit = Linear(h)`` initialised with std ``init_std`` and bias ``logit_bias``.
    """

    def __init__(self, d_model: int, init_std: float, logit_bias: float):
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.GELU(), nn.Linear(d_model, d_model))
        self.offset = nn.Linear(d_model, 2)
        self.logit = nn.Linear(d_model, 1)
        for lin in (self.offset, self.logit):
            nn.init.normal_(lin.weight, std=init_std)
        nn.init.zeros_(self.offset.bias)
        nn.init.constant_(self.logit.bias, logit_bias)

    def forward(self, x: torch.Tensor, scale_px: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (V, *, d); scale_px: (V,) or per node (V, *) -> offsets (V, *, 2) px, logits (V, *)."""
        h = self.norm(x)
        h = h + self.mlp(h)
        if scale_px.dim() == 1:
            scale_px = scale_px.reshape((-1,) + (1,) * (x.dim() - 2))
        return torch.tanh(self.offset(h)) * scale_px[..., None], self.logit(h)[..., 0]


class RayEmbedding(nn.Module):
    """MLP(3 -> d, LN, GELU, d) of unit camera-frame viewing directions."""

    def __init__(self, d_model: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(3, d_model), nn.LayerNorm(d_model), nn.GELU(), nn.Linear(d_model, d_model))

    def forward(self, dirs: torch.Tensor) -> torch.Tensor:
        return self.net(dirs)


class GeometricFeedback(nn.Module):
    """Fuse geometry (normalised xyz, log residual, valid-view count) with pose features into a target update."""

    def __init__(self, d_model: int, geo_dim: int, count_dim: int, dropout: float):
        super().__init__()
        self.count_dim = count_dim
        self.geo = nn.Sequential(nn.Linear(3 + 1 + count_dim, geo_dim), nn.GELU(), nn.Linear(geo_dim, geo_dim))
        nn.init.zeros_(self.geo[-1].weight)
        nn.init.zeros_(self.geo[-1].bias)
        self.norm = nn.LayerNorm(d_model)
        self.fuse = nn.Linear(d_model + geo_dim, d_model)
        self.drop = nn.Dropout(dropout)

    def forward(self, feats: torch.Tensor, xyz_norm: torch.Tensor, log_residual: torch.Tensor,
                num_views: torch.Tensor) -> torch.Tensor:
        """feats (P, J, d), xyz_norm (P, J, 3), log_residual (P, J), num_views (P, J) -> update (P, J, d)."""
        geo_in = torch.cat([xyz_norm, log_residual[..., None], sinusoidal_embedding(num_views, self.count_dim)], -1)
        geo = self.geo(geo_in.to(feats.dtype))
        return self.drop(self.fuse(torch.cat([self.norm(feats), geo], dim=-1)))


class FeedForward(nn.Module):
    """Pre-norm residual FFN ``x + Dropout(W2 Dropout(GELU(W1 LN(x))))``."""

    def __init__(self, d_model: int, d_ffn: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(d_model), nn.Linear(d_model, d_ffn), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(d_ffn, d_model), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


# ----------------------------------------------------------------------------- deformable sampling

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


def deformable_attention(module: ProjectiveDeformableAttention, maps: Sequence[PointMaps],
                         points_norm: torch.Tensor, query: torch.Tensor | None = None) -> torch.Tensor:
    """``module(feature_maps, points_norm, query)`` on maps prepared with :func:`prepare_point_maps`.

    The same computation as ``ProjectiveDeformableAttention.forward`` (its parameters, its
    reference-point query, offsets and level x point softmax), with the bilinear sampling and
    attention pooling done by :func:`sample_points`, so that the maps (their ones channel
    included) are laid out once for all decoder layers.

    Args:
        module: the attention (its weights are used).
        maps: L prepared maps of N = V (or B*V) images.
        points_norm: (N, M, 2) reference points in [0, 1].
        query: optional (N, M, d) added to every level's sampled query.

    Returns:
        (N, M, d).
    """
    N, M, _ = points_norm.shape
    nh, npt, L = module.n_heads, module.n_points, module.n_levels
    dh = module.d_model // nh
    affine = [module._level_affine(lvl) for lvl in range(L)]
    ones = points_norm.new_ones(N, M, 1)
    q = torch.stack([sample_points(m, points_norm[:, :, None], ones) @ a_in.t()
                     for m, (a_in, _) in zip(maps, affine)], 2)  # (N, M, L, d)
    if query is not None:
        q = q + query[:, :, None]
    off = module.sampling_offsets(q).view(N, M, L, nh, npt, 2)
    logits = module.attention_weights(q).view(N, M, L, nh, npt)
    attn = logits.permute(0, 1, 3, 2, 4).reshape(N, M, nh, L * npt).softmax(-1).view(N, M, nh, L, npt)
    out = q.new_zeros(N, M, nh, dh)
    for lvl, (m, (_, a_val)) in enumerate(zip(maps, affine)):
        norm = torch.tensor([m.width, m.height], dtype=off.dtype, device=off.device)
        loc = points_norm[:, :, None, None] + off[:, :, lvl] / norm  # (N, M, nh, npt, 2)
        pooled = sample_points(m, loc.reshape(N, M * nh, npt, 2), attn[:, :, :, lvl].reshape(N, M * nh, npt))
        out = out + torch.einsum("nmhc,hdc->nmhd", pooled.view(N, M, nh, -1), a_val.view(nh, dh, -1))
    return module.output_proj(out.reshape(N, M, module.d_model))
