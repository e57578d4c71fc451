"""Static-trunk hypergraph denoiser (ours, for CPU latency): the heavy layers run once per frame.

Dimension legend: M nodes (global ids), E hyperedges, B graphs (frames), d the trunk
width, ds the per-step width (``DenoiserConfig.step_d_model``).

The release denoiser (:class:`~dispose.assignment.denoiser.HypergraphDenoiser`) feeds the
diffusion state x_t into its first layer, so all of its layers run at every DDIM step. Here
the network is split in two (``DenoiserConfig.static_layers`` > 0):

1. **Trunk**, once per sampling run (:meth:`SplitHypergraphDenoiser.precompute`): node
   projection, cue embedding ``MLP(logit(clamp(z)))`` and ``static_layers`` x
   :class:`~dispose.assignment.denoiser_layers.HypergraphAttentionLayer` (node->edge and
   edge->node attention, per-edge AdaLN on the cue, learned node-side modulation), then a
   LayerNorm and a projection to width ds. Nothing here depends on (x_t, t).
2. **Step**, at every DDIM step: the release's noise gate ``s(t) = floor + (1 - floor)
   sqrt(1 - alpha_bar_t)`` scales the trunk's node and edge states (static evidence fades as
   t -> 0, as in the release); nodes ``s * n + time``; edges ``LN(Linear(x_t) + time)`` with
   FiLM on ``s * e``; ``num_layers - static_layers`` attention layers of width ds whose AdaLN is
   conditioned on the (per graph) time embedding only; the set-to-edge head; clip.

Cost per step ``O((E + M) ds^2)`` instead of ``O((E + M) d^2 num_layers)``; the trunk costs
one release-style call per sampling run. It is a different network from the release's and
needs its own checkpoint (``Stage1Config.split``; docs/stage1_speed.md).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from dispose.assignment.denoiser import (
    DenoiserConfig,
    HypergraphDenoiser,
    _shared_time,
    noise_gate,
    per_graph,
    static_inputs,
)
from dispose.assignment.denoiser_layers import HypergraphAttentionLayer, SetToEdgeHead, _zero, mlp, timestep_embedding
from dispose.assignment.hypergraph_layout import HypergraphLayout
from dispose.checks import check_shape
from dispose.errors import DisposeInputError


class TrunkCache(NamedTuple):
    """The trunk's output for one batch of graphs (reused by every step of a sampling run).

    Attributes:
        layout: the batch's :class:`HypergraphLayout`.
        node: (M, ds) node states; edge: (E, ds) edge states (both ungated).
        edge_film: (E, 2 ds) the step FiLM's weight times ``edge`` (bias and gate added per step).
    """

    layout: HypergraphLayout
    node: torch.Tensor
    edge: torch.Tensor
    edge_film: torch.Tensor


class SplitHypergraphDenoiser(nn.Module):
    """f_theta with a static trunk (see module doc); same call signature as ``HypergraphDenoiser``."""

    def __init__(self, cfg: DenoiserConfig):
        super().__init__()
        if not 0 < cfg.static_layers < cfg.num_layers:
            raise DisposeInputError(f"static_layers={cfg.static_layers} with num_layers={cfg.num_layers}",
                                    field="denoiser.static_layers",
                                    fix="use 1 <= static_layers < num_layers (0 = the release's denoiser)")
        if cfg.global_edge_attention:
            raise DisposeInputError("global_edge_attention is not available with static_layers > 0",
                                    field="denoiser.global_edge_attention", fix="set it to false")
        self.cfg = cfg
        d, ds = cfg.d_model, cfg.step_width
        self.node_proj = nn.Linear(cfg.node_in_dim, d)
        self.cue_mlp = mlp(1, d, d)
        # node-side AdaLN input of the trunk layers: a learned vector (the trunk has no time)
        self.trunk_cond = nn.Parameter(torch.zeros(1, d))
        self.trunk = nn.ModuleList(HypergraphAttentionLayer(d, cfg.heads, cfg.dropout, cfg.ffn_ratio)
                                   for _ in range(cfg.static_layers))
        self.node_out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, ds))
        self.edge_out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, ds))
        self.time_mlp = mlp(ds, ds, ds)
        self.state_proj = nn.Linear(1, ds)
        self.state_norm = nn.LayerNorm(ds)
        self.edge_film = _zero(nn.Linear(ds, 2 * ds))
        self.layers = nn.ModuleList(HypergraphAttentionLayer(ds, cfg.step_heads, cfg.dropout, cfg.ffn_ratio)
                                    for _ in range(cfg.num_layers - cfg.static_layers))
        self.final_norm = nn.LayerNorm(ds)
        self.head = SetToEdgeHead(ds, cfg.dropout, cfg.head_init_std)

    def precompute(self, node_feat: torch.Tensor, graph: torch.Tensor | HypergraphLayout, cue: torch.Tensor,
                   edge_batch: torch.Tensor | None = None, node_batch: torch.Tensor | None = None,
                   num_graphs: int | None = None) -> TrunkCache:
        """The trunk on node features (M, node_in_dim), a graph and cues (E,) in [0, 1]."""
        cfg = self.cfg
        layout, cue_emb = static_inputs(self.cue_mlp, cfg, node_feat, graph, cue, edge_batch, node_batch, num_graphs)
        h_n, h_e = self.node_proj(node_feat), cue_emb
        for layer in self.trunk:
            h_n, h_e = layer(h_n, h_e, self.trunk_cond, cue_emb, layout)
        node, edge = self.node_out(h_n), self.edge_out(h_e)
        return TrunkCache(layout, node, edge, F.linear(edge, self.edge_film.weight))

    def _time_and_gate(self, t: torch.Tensor, alpha_bar_t: torch.Tensor | None, dtype: torch.dtype
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B', ds) time embedding and (B', 1) noise gate (None when ``noise_gate`` is off)."""
        cfg = self.cfg
        temb = self.time_mlp(timestep_embedding(t, cfg.step_width, cfg.time_max_period).to(dtype))
        return temb, noise_gate(cfg, alpha_bar_t, dtype)

    def forward(self, node_feat: torch.Tensor | None, graph: torch.Tensor | HypergraphLayout | None,
                x_t: torch.Tensor, cue: torch.Tensor | None, t: torch.Tensor, edge_batch: torch.Tensor | None = None,
                node_batch: torch.Tensor | None = None, alpha_bar_t: torch.Tensor | None = None,
                cache: TrunkCache | None = None) -> torch.Tensor:
        """(E,) u0_hat from x_t (E,) at t (B,) (alpha_bar_t (B,) when ``noise_gate``); the trunk
        from ``cache`` (:meth:`precompute`) or, without one, from node_feat, graph and cue."""
        if cache is None:
            cache = self.precompute(node_feat, graph, cue, edge_batch, node_batch, int(t.reshape(-1).shape[0]))
        elif graph is not None and graph is not cache.layout:
            raise DisposeInputError("graph is not the layout the cache was built on", field="graph",
                                    fix="pass graph=None or cache.layout")
        layout = cache.layout
        dims = {"E": layout.num_edges, "B": layout.num_graphs}
        check_shape(x_t, "E", dims, "x_t")
        t = per_graph(t, dims, "t")
        if alpha_bar_t is not None:
            alpha_bar_t = per_graph(alpha_bar_t, dims, "alpha_bar_t")
        t, alpha_bar_t = _shared_time(t, alpha_bar_t)  # (1,) rows broadcast when all graphs share t
        dtype = cache.node.dtype
        temb, gate = self._time_and_gate(t, alpha_bar_t, dtype)
        temb_e = layout.per_edge(temb)
        state = torch.addcmul(self.state_proj.bias, x_t.to(dtype)[:, None], self.state_proj.weight[:, 0])
        if gate is None:
            h_n, film = cache.node + layout.per_node(temb), cache.edge_film + self.edge_film.bias
        else:
            h_n = torch.addcmul(layout.per_node(temb), cache.node, layout.per_node(gate))
            film = torch.addcmul(self.edge_film.bias, cache.edge_film, layout.per_edge(gate))
        gamma, beta = film.chunk(2, -1)
        h_e = torch.addcmul(beta, self.state_norm(state + temb_e), 1.0 + gamma)
        for layer in self.layers:  # AdaLN on time only: (B', 8 ds) rows, broadcast to the edges
            h_n, h_e = layer(h_n, h_e + state, temb, None, layout, layout.per_edge(layer.ada_edge(temb)))
        out = self.head(h_n, self.final_norm(h_e), layout)
        return out.clamp(-self.cfg.output_clip, self.cfg.output_clip)


def make_denoiser(cfg: DenoiserConfig) -> nn.Module:
    """The denoiser of a config: the release's network, or the static-trunk one when ``static_layers`` > 0."""
    return SplitHypergraphDenoiser(cfg) if cfg.static_layers > 0 else HypergraphDenoiser(cfg)
