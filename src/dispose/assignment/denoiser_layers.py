"""Building blocks of the Stage I denoiser: time embedding, hypergraph attention layer
(node->edge and edge->node attention with max aggregation, DiT AdaLN), global hyperedge
attention and the set-to-edge head. Shapes: M nodes, E edges, I incidences, d width.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dispose.assignment.hypergraph_layout import HypergraphLayout
from dispose.quiet_imports import without_torch_jit_deprecation

with without_torch_jit_deprecation():
    from torch_geometric.utils import softmax as segment_softmax


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float) -> torch.Tensor:
    """(B,) timesteps -> (B, dim) ``[cos, sin]`` with frequencies ``exp(-ln(P) i / (half - 1))``."""
    half = dim // 2
    i = torch.arange(half, dtype=torch.float32, device=t.device)
    freqs = torch.exp(-math.log(max_period) * i / max(half - 1, 1))
    args = t.to(torch.float32)[:, None] * freqs[None, :]
    emb = torch.cat([torch.cos(args), torch.sin(args)], -1)
    return F.pad(emb, (0, dim - 2 * half))


def mlp(d_in: int, d_hidden: int, d_out: int, dropout: float = 0.0) -> nn.Sequential:
    """Linear -> SiLU -> Dropout -> Linear -> Dropout (timm ``Mlp`` layout)."""
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.SiLU(), nn.Dropout(dropout), nn.Linear(d_hidden, d_out),
                         nn.Dropout(dropout))


def _modulate(x: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    return F.layer_norm(x, x.shape[-1:], eps=1e-6) * (1.0 + scale) + shift


def _zero(linear: nn.Linear) -> nn.Linear:
    nn.init.zeros_(linear.weight)
    if linear.bias is not None:
        nn.init.zeros_(linear.bias)
    return linear


class _Aggregate(nn.Module):
    """Multi-head attention of receivers over their incident senders, concatenated with a max."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.heads, self.dropout = heads, dropout
        self.q = nn.Linear(d, d, bias=False)
        self.kv = nn.Linear(d, 2 * d, bias=False)
        self.out = nn.Linear(2 * d, d)

    def forward(self, recv: torch.Tensor, send: torch.Tensor, r_idx: torch.Tensor, s_idx: torch.Tensor) -> torch.Tensor:
        """recv (R, d) queries, send (S, d) sources, incidences (r_idx, s_idx) (I,) -> (R, d)."""
        R, d = recv.shape
        h, dh = self.heads, d // self.heads
        q = self.q(recv).view(R, h, dh)
        k, v = self.kv(send).chunk(2, -1)
        k_i, v_i = k.index_select(0, s_idx).view(-1, h, dh), v.index_select(0, s_idx)  # (I, h, dh), (I, d)
        logit = (q.index_select(0, r_idx) * k_i).sum(-1) / math.sqrt(dh)  # (I, h)
        alpha = segment_softmax(logit, r_idx, num_nodes=R)
        alpha = F.dropout(alpha, self.dropout, self.training)
        msg = (alpha[..., None] * v_i.view(-1, h, dh)).reshape(-1, d)
        att = recv.new_zeros(R, d).index_add_(0, r_idx, msg)
        idx = r_idx[:, None].expand_as(v_i)
        mx = recv.new_zeros(R, d).scatter_reduce(0, idx, v_i, "amax", include_self=False)  # empty -> 0
        return self.out(torch.cat([att, mx], -1))


class HypergraphAttentionLayer(nn.Module):
    """Node->edge then edge->node attention with DiT AdaLN; identity at initialisation.

    AdaLN chunks per side (zero-init): source scale/shift, target scale/shift,
    attention gate, FFN scale/shift, FFN gate. ``separable``: the edge chunks are
    ``ada_edge(cue) (no bias) * gate + ada_edge_time(time)`` (:meth:`edge_modulation`).
    """

    def __init__(self, d: int, heads: int, dropout: float, ffn_ratio: int, separable: bool = False):
        super().__init__()
        self.to_edge = _Aggregate(d, heads, dropout)
        self.to_node = _Aggregate(d, heads, dropout)
        self.ffn_edge = mlp(d, ffn_ratio * d, d, dropout)
        self.ffn_node = mlp(d, ffn_ratio * d, d, dropout)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        self.ada_node = nn.Sequential(nn.SiLU(), _zero(nn.Linear(d, 8 * d)))
        self.ada_edge = nn.Sequential(nn.SiLU(), _zero(nn.Linear(d, 8 * d, bias=not separable)))
        self.ada_edge_time = nn.Sequential(nn.SiLU(), _zero(nn.Linear(d, 8 * d))) if separable else None

    def edge_modulation(self, cue_part: torch.Tensor, temb: torch.Tensor, gate: torch.Tensor | None,
                        layout: HypergraphLayout) -> torch.Tensor:
        """Separable edge AdaLN (E, 8d) from ``cue_part = ada_edge(cue_emb)`` (E, 8d), time (B, d), gate (B, 1)."""
        time = layout.per_edge(self.ada_edge_time(temb))
        return cue_part + time if gate is None else torch.addcmul(time, cue_part, layout.per_edge(gate))

    def forward(self, h_n: torch.Tensor, h_e: torch.Tensor, cond_n: torch.Tensor, cond_e: torch.Tensor | None,
                layout: HypergraphLayout, edge_mod: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """h_n (M, d), h_e (E, d); cond_n (B, d) per graph, cond_e (E, d) per edge, or the
        edge AdaLN output ``edge_mod`` (E, 8d) itself (then ``cond_e`` is unused)."""
        n_src_s, n_src_b, n_tgt_s, n_tgt_b, n_gate, n_ffn_s, n_ffn_b, n_ffn_g = \
            layout.per_node(self.ada_node(cond_n)).chunk(8, -1)
        edge_mod = self.ada_edge(cond_e) if edge_mod is None else edge_mod
        e_src_s, e_src_b, e_tgt_s, e_tgt_b, e_gate, e_ffn_s, e_ffn_b, e_ffn_g = edge_mod.chunk(8, -1)
        ni, ei = layout.inc_node, layout.inc_edge
        # nodes -> edges
        upd = self.to_edge(_modulate(h_e, e_tgt_s, e_tgt_b), _modulate(h_n, n_src_s, n_src_b), ei, ni)
        h_e = h_e + e_gate * upd
        h_e = h_e + e_ffn_g * self.ffn_edge(_modulate(h_e, e_ffn_s, e_ffn_b))
        # edges -> nodes
        upd = self.to_node(_modulate(h_n, n_tgt_s, n_tgt_b), _modulate(h_e, e_src_s, e_src_b), ni, ei)
        h_n = h_n + n_gate * upd
        h_n = h_n + n_ffn_g * self.ffn_node(_modulate(h_n, n_ffn_s, n_ffn_b))
        return h_n, h_e


class GlobalEdgeAttention(nn.Module):
    """Self-attention among the hyperedges of each graph (padded per graph), post-norm, then FFN."""

    def __init__(self, d: int, heads: int, dropout: float, ffn_ratio: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)
        self.ffn = mlp(d, ffn_ratio * d, d, dropout)

    def forward(self, h_e: torch.Tensor, layout: HypergraphLayout) -> torch.Tensor:
        if layout.num_edges == 0:
            return h_e
        d = h_e.shape[-1]
        if layout.dense_is_view:
            dense = h_e.view(layout.num_graphs, layout.max_edges, d)
        else:
            dense = h_e.new_zeros(layout.num_graphs, layout.max_edges, d)
            dense[layout.edge_batch, layout.dense_pos] = h_e
        a, _ = self.attn(dense, dense, dense, key_padding_mask=layout.pad_mask, need_weights=False)
        y = self.norm1(dense + self.drop(a))
        y = self.norm2(y + self.ffn(y))
        return y.view(-1, d) if layout.dense_is_view else y[layout.edge_batch, layout.dense_pos]


class SetToEdgeHead(nn.Module):
    """Mean of member-node MLP features, FiLM from the edge embedding, concat, Linear(2d -> 1)."""

    def __init__(self, d: int, dropout: float, init_std: float):
        super().__init__()
        self.member = mlp(d, d, d, dropout)
        self.set_mlp = mlp(d, d, d, dropout)
        self.film = nn.Sequential(nn.Linear(d, 2 * d), nn.SiLU(), _zero(nn.Linear(2 * d, 2 * d)))
        self.out = nn.Linear(2 * d, 1)
        nn.init.normal_(self.out.weight, 0.0, init_std)
        nn.init.zeros_(self.out.bias)

    def forward(self, h_n: torch.Tensor, h_e: torch.Tensor, layout: HypergraphLayout) -> torch.Tensor:
        members = self.member(h_n).index_select(0, layout.inc_node)
        pooled = h_e.new_zeros(h_e.shape).index_add_(0, layout.inc_edge, members)
        pooled = pooled / layout.edge_count.to(h_e.dtype)
        gamma, beta = self.film(h_e).chunk(2, -1)
        s = self.set_mlp((1.0 + gamma) * pooled + beta)
        return self.out(torch.cat([s, h_e], -1))[:, 0]
