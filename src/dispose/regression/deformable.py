"""Projective multi-scale deformable attention in pure PyTorch (grid_sample), for Stage II.

A local minimal version, kept until ``dispose.assignment.node_features`` provides
the shared module (release: ``src/models/shared/proj_attention.py``, ``ProjAttn``).

For each query (a projected joint in one view) with reference point ``r`` in
normalised image coordinates ``[0, 1]^2``:

1. at every level l, bilinearly sample the feature map at ``r`` and add the query
   embedding: ``q_l = F_l(r) + query``;
2. from ``q_l`` predict, per head h and point k, a 2D offset (level pixels, divided
   by the level's (W_l, H_l)) and an attention logit;
3. softmax the logits over levels x points per head, sample the value-projected
   maps at ``r + offset`` and sum; an output projection gives d_model channels.

Initialisation follows Deformable-DETR: zero offset weights with a per-head unit
direction bias scaled by (k + 1), zero attention weights (uniform), xavier value
and output projections. Cost per view: Q * L * heads * points bilinear samples of
d/heads channels, plus one d x d projection of every map pixel per level.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def sample_maps(feature_map: torch.Tensor, points_norm: torch.Tensor) -> torch.Tensor:
    """Bilinear samples (V, Q, C) of a (V, C, H, W) map at (V, Q, 2) normalised points (zeros outside)."""
    grid = (2 * points_norm - 1)[:, :, None, :].to(feature_map.dtype)  # (V, Q, 1, 2)
    out = F.grid_sample(feature_map, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out[..., 0].transpose(1, 2)


class ProjectiveDeformableAttention(nn.Module):
    """Multi-scale deformable attention at projected reference points.

    Args:
        d_model: channels of the query, of every feature level and of the output.
        n_levels: number of feature levels.
        n_heads: attention heads (must divide d_model).
        n_points: sampling points per head and level.
    """

    def __init__(self, d_model: int, n_levels: int, n_heads: int, n_points: int):
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} must be divisible by n_heads={n_heads}")
        self.d_model, self.n_levels, self.n_heads, self.n_points = d_model, n_levels, n_heads, n_points
        self.offsets = nn.ModuleList([nn.Linear(d_model, n_heads * n_points * 2) for _ in range(n_levels)])
        self.logits = nn.ModuleList([nn.Linear(d_model, n_heads * n_points) for _ in range(n_levels)])
        self.value_proj = nn.Linear(d_model, d_model)
        self.output_proj = nn.Linear(d_model, d_model)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        angles = torch.arange(self.n_heads, dtype=torch.float32) * (2 * math.pi / self.n_heads)
        dirs = torch.stack([angles.cos(), angles.sin()], -1)
        dirs = dirs / dirs.abs().max(-1, keepdim=True).values  # (heads, 2), max coordinate 1
        scale = torch.arange(1, self.n_points + 1, dtype=torch.float32)[None, :, None]
        bias = (dirs[:, None, :] * scale).reshape(-1)  # (heads * points * 2)
        for off, att in zip(self.offsets, self.logits):
            nn.init.zeros_(off.weight)
            with torch.no_grad():
                off.bias.copy_(bias)
            nn.init.zeros_(att.weight)
            nn.init.zeros_(att.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, query: torch.Tensor, points_norm: torch.Tensor,
                feature_maps: tuple[torch.Tensor, ...] | list[torch.Tensor]) -> torch.Tensor:
        """Attend.

        Args:
            query: (V, Q, d) query embeddings (or (Q, d), shared by the views).
            points_norm: (V, Q, 2) reference points, normalised image coordinates in [0, 1].
            feature_maps: n_levels maps (V, d, H_l, W_l).

        Returns:
            (V, Q, d).
        """
        if len(feature_maps) != self.n_levels:
            raise ValueError(f"expected {self.n_levels} feature levels, got {len(feature_maps)}")
        V, Q, _ = points_norm.shape
        Hh, K, dh = self.n_heads, self.n_points, self.d_model // self.n_heads
        if query.dim() == 2:
            query = query.unsqueeze(0).expand(V, -1, -1)
        logits, locs, values = [], [], []
        for level, fmap in enumerate(feature_maps):
            H_l, W_l = fmap.shape[-2:]
            q = sample_maps(fmap, points_norm) + query  # (V, Q, d)
            size = torch.tensor([W_l, H_l], dtype=q.dtype, device=q.device)
            off = self.offsets[level](q).reshape(V, Q, Hh, K, 2) / size
            locs.append(points_norm[:, :, None, None, :].to(q.dtype) + off)  # (V, Q, Hh, K, 2)
            logits.append(self.logits[level](q).reshape(V, Q, Hh, K))
            val = self.value_proj(fmap.flatten(2).transpose(1, 2))  # (V, H_l W_l, d)
            values.append(val.transpose(1, 2).reshape(V * Hh, dh, H_l, W_l))
        attn = torch.stack(logits, dim=3).reshape(V, Q, Hh, self.n_levels * K).softmax(-1)
        attn = attn.reshape(V, Q, Hh, self.n_levels, K)
        out = query.new_zeros(V * Hh, dh, Q)
        for level, val in enumerate(values):
            grid = (2 * locs[level] - 1).permute(0, 2, 1, 3, 4).reshape(V * Hh, Q, K, 2)
            sampled = F.grid_sample(val, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            w = attn[:, :, :, level].permute(0, 2, 1, 3).reshape(V * Hh, 1, Q, K)
            out = out + (sampled * w).sum(-1)  # (V*Hh, dh, Q)
        out = out.reshape(V, Hh * dh, Q).transpose(1, 2)
        return self.output_proj(out)
