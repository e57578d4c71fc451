"""Building blocks of the Stage II decoder layer (release: graph_decoder.py, Sec. 6.2 of the release facts).

Small modules only; the layer's data flow lives in :mod:`dispose.regression.decoder`.
"""
from __future__ import annotations

import atexit
import math
import os
import sys
import tempfile

import torch
from torch import nn

from dispose.quiet_imports import without_torch_jit_deprecation
from dispose.regression.hypergraphs import Incidence

with without_torch_jit_deprecation():
    from torch_geometric.nn import HypergraphConv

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


def remove_generated_propagate_files() -> None:
    """Delete the module files PyG writes into the temp folder for each process's ``propagate``.

    ``torch_geometric.template.module_from_template`` renders ``HypergraphConv.propagate`` into a
    ``NamedTemporaryFile(delete=False)`` once per process and never removes it, so every run
    would leave one file in /tmp. Registered with :mod:`atexit`; the module stays loaded.
    """
    tmp = os.path.realpath(tempfile.gettempdir())
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None) or ""
        if name.startswith("torch_geometric.") and "_propagate" in name and \
                os.path.realpath(os.path.dirname(path)) == tmp and os.path.isfile(path):
            try:
                os.unlink(path)
            except OSError:
                pass  # another process or a cleaner got there first


atexit.register(remove_generated_propagate_files)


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
