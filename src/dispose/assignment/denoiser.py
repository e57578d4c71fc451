"""The Stage I hypergraph denoiser f_theta(X_t, t) -> u0_hat (one scalar per hyperedge).

Dimension legend: M nodes (2D candidates of all graphs, global ids), E hyperedges,
I incidences (real node-in-edge entries), B graphs (frames) in the batch, d width.

Architecture (release facts sec. 4; paper Sec. 3.1 and appendix "Network
Architecture Details"):

1. sinusoidal time embedding -> MLP (SiLU), added to both streams;
2. noise gate ``s = floor + (1 - floor) sqrt(1 - alpha_bar_t)`` on the node
   projection and the cue embedding (static cues fade as t -> 0);
3. cue embedding ``MLP(logit(clamp(z)))``;
4. nodes ``Linear(X) * s + time``; edges ``Linear(1->d)(x_t) + time`` followed by
   FiLM on the cue;
5. ``num_layers`` x :class:`HypergraphAttentionLayer` (node->edge attention + max,
   edge FFN, edge->node attention + max, node FFN; DiT AdaLN with zero-init gates),
   the state embedding re-added before each;
6. optional global self-attention among the hyperedges of each graph (release only);
7. set-to-edge head -> u0_hat, clipped to +-``output_clip``.

Graphs of different sizes are batched as one flat hypergraph; no Python loop runs
over edges, nodes or graphs. The incidence list and the padded per-graph layout are
built once per hypergraph (:meth:`HypergraphLayout.build`) and reused over the
diffusion steps. Cost per call: ``O((E + M) d^2 + I d)``, plus ``O(sum_b E_b^2 d)``
for the global attention. No parameter depends on the number of views V.

Fast inference (ours, off by default; see ``docs/stage1_speed.md``):
:meth:`DenoiserConfig.fast` (narrow, no global attention) with
``cue_conditioning="separable"``: the edge AdaLN becomes
``gate_b * W_c SiLU(cue_emb) + Linear(SiLU(time_b))``, so its per-edge part does not
depend on t or x_t. :meth:`HypergraphDenoiser.precompute` computes everything that does
not depend on (x_t, t) once per sampling run (:class:`StaticCache`: node projection, cue
embedding and its FiLM, the per-layer cue part of the edge AdaLN), and
``forward(..., cache=cache)`` reuses it (any ``cue_conditioning``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from dispose.assignment.denoiser_layers import (GlobalEdgeAttention, HypergraphAttentionLayer,
                                                SetToEdgeHead, _zero, mlp, timestep_embedding)
from dispose.assignment.hypergraph_layout import HypergraphLayout
from dispose.checks import check_choice, check_shape
from dispose.errors import DisposeInputError

CUE_CONDITIONING = ("joint", "separable")


@dataclass(frozen=True)
class DenoiserConfig:
    """Hypergraph denoiser hyper-parameters; defaults are the release's."""

    node_in_dim: int = 192  # release: ProjAttn output width
    d_model: int = 192  # release: configs/model/Assignment/HGDiffusion.yaml (paper: h_d = 256)
    num_layers: int = 2  # release: HGDiffusion.yaml (paper: 4)
    heads: int = 4  # release: HGDiffusion.yaml
    dropout: float = 0.1  # release: HGDiffusion.yaml
    noise_gate: bool = True  # release: noise_gate_static_conditioning (not in the paper)
    noise_gate_floor: float = 0.0  # release: noise_gate_static_floor
    global_edge_attention: bool = True  # release: GraphAttention after the layers (not in the paper)
    global_heads: int = 4  # release: GraphAttention num_heads
    ffn_ratio: int = 4  # release: Mlp(d, 4d, d)
    cue_eps: float = 1e-6  # release: ZCueEmbedder clamp
    time_max_period: float = 10000.0  # release: SinCosTimestepEmbedding
    head_init_std: float = 1e-3  # release: HyperEdgeHead classifier N(0, 1e-3)
    output_clip: float = 30.0  # release: u-space clip +-30
    uniform_mass: float = 0.1  # release: capacity marginal 1/N, N = 10 slots (direct regression input)
    cue_conditioning: str = "joint"  # release: edge AdaLN on time + cue; "separable" (ours, cacheable)
    # ours (denoiser_split.py): the first static_layers layers see neither x_t nor t and run once per
    # sampling run; 0 = the release's network, where every layer runs at every DDIM step
    static_layers: int = 0
    step_d_model: int = 0  # ours: width of the per-step layers when static_layers > 0 (0 = d_model)
    step_heads: int = 4  # ours: attention heads of the per-step layers

    @property
    def step_width(self) -> int:
        """Width of the layers that run at every step (``d_model`` unless split)."""
        return self.step_d_model or self.d_model

    @classmethod
    def paper(cls, node_in_dim: int = 192) -> "DenoiserConfig":
        """The paper's denoiser: h_d = 256, 4 layers, no noise gate, no global attention."""
        return cls(node_in_dim=node_in_dim, d_model=256, num_layers=4, noise_gate=False,
                   global_edge_attention=False)

    @classmethod
    def fast(cls, node_in_dim: int = 64, d_model: int = 64) -> "DenoiserConfig":
        """Ours, for CPU inference: width 64, 2 layers, 4 heads, FFN ratio 2, no global
        attention, separable (cacheable) cue conditioning; noise gate as the release.

        Accuracy trade-off: ~25x fewer multiply-adds per edge than the release, and the
        cue cannot interact with t inside the AdaLN; it must be trained and evaluated
        as its own checkpoint (docs/stage1_speed.md).
        """
        return cls(node_in_dim=node_in_dim, d_model=d_model, num_layers=2, heads=4, global_heads=4,
                   ffn_ratio=2, global_edge_attention=False, cue_conditioning="separable")

    @classmethod
    def split(cls, node_in_dim: int = 96, d_model: int = 96, static_layers: int = 2, step_layers: int = 1,
              step_d_model: int = 32) -> "DenoiserConfig":
        """Ours, for CPU latency: ``static_layers`` trunk layers of width ``d_model`` run once per
        sampling run, then ``step_layers`` layers of width ``step_d_model`` per DDIM step
        (:class:`~dispose.assignment.denoiser_split.SplitHypergraphDenoiser`); no global attention."""
        return cls(node_in_dim=node_in_dim, d_model=d_model, num_layers=static_layers + step_layers,
                   global_edge_attention=False, static_layers=static_layers, step_d_model=step_d_model)

    def __post_init__(self):
        if self.static_layers < 0 or self.step_d_model < 0:
            raise DisposeInputError("static_layers and step_d_model must be >= 0", field="denoiser.static_layers",
                                    fix="use 0 for the release's denoiser")
        check_choice(self.cue_conditioning, CUE_CONDITIONING, "cue_conditioning")
        for name, heads in (("heads", self.heads), ("global_heads", self.global_heads)):
            if self.d_model % heads:
                raise DisposeInputError(f"d_model={self.d_model} is not divisible by {name}={heads}",
                                        field=f"denoiser.{name}", fix="choose a head count dividing d_model")
        if self.static_layers and self.step_width % self.step_heads:  # the split denoiser's per-step layers
            raise DisposeInputError(f"the per-step width {self.step_width} (step_d_model, else d_model) is not "
                                    f"divisible by step_heads={self.step_heads}", field="denoiser.step_heads",
                                    fix="choose a head count dividing step_d_model")




def noise_gate(cfg: DenoiserConfig, alpha_bar_t: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor | None:
    """(B, 1) release noise gate ``floor + (1 - floor) sqrt(1 - alpha_bar_t)`` of (B,) signal levels
    (static conditioning fades as t -> 0), or None when ``cfg.noise_gate`` is off."""
    if not cfg.noise_gate:
        return None
    if alpha_bar_t is None:
        raise DisposeInputError("noise_gate=True needs alpha_bar_t", field="alpha_bar_t",
                                fix="pass the schedule's alpha_bar at t, or set noise_gate=False")
    a = alpha_bar_t.reshape(-1).to(dtype)
    return (cfg.noise_gate_floor + (1.0 - cfg.noise_gate_floor) * (1.0 - a).clamp_min(0).sqrt())[:, None]


def _shared_time(t: torch.Tensor, alpha_bar_t: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(B,) t and alpha_bar -> (1,) when every graph has the same values (else unchanged)."""
    t = t.reshape(-1)
    a = None if alpha_bar_t is None else alpha_bar_t.reshape(-1)
    same = t.numel() == 1 or bool((t == t[:1]).all())
    if a is not None and a.numel() > 1:
        same = same and bool((a == a[:1]).all())
    return (t[:1], None if a is None else a[:1]) if same else (t, a)


def graph_layout(node_feat: torch.Tensor, graph: torch.Tensor | HypergraphLayout, edge_batch: torch.Tensor | None,
                 node_batch: torch.Tensor | None, num_graphs: int | None) -> HypergraphLayout:
    """``graph`` when it is a layout already, else the layout of (E, V) global node ids over node_feat's M nodes."""
    return graph if isinstance(graph, HypergraphLayout) else HypergraphLayout.build(
        graph, int(node_feat.shape[0]), edge_batch, node_batch, num_graphs)


def per_graph(x: torch.Tensor, dims: dict[str, int], name: str) -> torch.Tensor:
    """(B,) values, one per graph: a single value is broadcast to ``dims["B"]``; shape-checked."""
    x = x.reshape(-1).expand(dims["B"]) if x.numel() == 1 else x
    check_shape(x, "B", dims, name)
    return x


def embed_cue(cue_mlp: nn.Module, cue: torch.Tensor, cfg: DenoiserConfig, dtype: torch.dtype) -> torch.Tensor:
    """(E, d) embedding ``cue_mlp(logit(z))`` of cues z (E,) in [0, 1], clamped to [cue_eps, 1 - cue_eps]."""
    z = cue.to(dtype).clamp(cfg.cue_eps, 1.0 - cfg.cue_eps)
    return cue_mlp(torch.logit(z)[:, None])


def static_inputs(cue_mlp: nn.Module, cfg: DenoiserConfig, node_feat: torch.Tensor,
                  graph: torch.Tensor | HypergraphLayout, cue: torch.Tensor, edge_batch: torch.Tensor | None,
                  node_batch: torch.Tensor | None, num_graphs: int | None) -> tuple[HypergraphLayout, torch.Tensor]:
    """The layout and the (E, d) cue embedding of a precompute call, node features (M, node_in_dim)
    and cues (E,) shape-checked against the graph."""
    layout = graph_layout(node_feat, graph, edge_batch, node_batch, num_graphs)
    dims = {"M": layout.num_nodes, "E": layout.num_edges}
    check_shape(node_feat, f"M {cfg.node_in_dim}", dims, "node_feat")
    check_shape(cue, "E", dims, "cue")
    return layout, embed_cue(cue_mlp, cue, cfg, node_feat.dtype)


class StaticCache(NamedTuple):
    """What a denoiser call computes from (node features, graph, cues) alone; reuse it for
    every step of one sampling run (:meth:`HypergraphDenoiser.precompute`). Ungated:
    the noise gate (per graph) is applied at each step.

    Attributes:
        layout: the batch's :class:`HypergraphLayout`.
        node_proj: (M, d) ``node_proj(node_feat)``.
        cue_emb: (E, d) ``cue_mlp(logit(z))``.
        cue_film: (E, 2d) ``cue_film`` weight times ``cue_emb`` (bias added per step).
        edge_mod: separable: per layer (E, 8d) ``ada_edge(cue_emb)``; joint: ().
    """

    layout: HypergraphLayout
    node_proj: torch.Tensor
    cue_emb: torch.Tensor
    cue_film: torch.Tensor
    edge_mod: tuple[torch.Tensor, ...]


class HypergraphDenoiser(nn.Module):
    """f_theta: node features, diffusion state x_t and cues -> u0_hat per hyperedge (see module doc)."""

    def __init__(self, cfg: DenoiserConfig = DenoiserConfig()):
        super().__init__()
        if cfg.static_layers:
            raise DisposeInputError(f"static_layers={cfg.static_layers} needs the static-trunk network",
                                    field="denoiser.static_layers",
                                    fix="build it with dispose.assignment.denoiser_split.make_denoiser")
        self.cfg = cfg
        d = cfg.d_model
        self.time_mlp = mlp(d, d, d)
        self.cue_mlp = mlp(1, d, d)
        self.node_proj = nn.Linear(cfg.node_in_dim, d)
        self.state_proj = nn.Linear(1, d)
        self.cue_norm = nn.LayerNorm(d)
        self.cue_film = _zero(nn.Linear(d, 2 * d))
        separable = cfg.cue_conditioning == "separable"
        self.layers = nn.ModuleList(HypergraphAttentionLayer(d, cfg.heads, cfg.dropout, cfg.ffn_ratio, separable)
                                    for _ in range(cfg.num_layers))
        self.final_norm = nn.LayerNorm(d)
        self.global_attention = (GlobalEdgeAttention(d, cfg.global_heads, cfg.dropout, cfg.ffn_ratio)
                                 if cfg.global_edge_attention else None)
        self.head = SetToEdgeHead(d, cfg.dropout, cfg.head_init_std)

    def _time_and_gate(self, t: torch.Tensor, alpha_bar_t: torch.Tensor | None, dtype: torch.dtype,
                       dims: dict[str, int]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, d) time embedding and (B, 1) noise gate (None when ``noise_gate`` is off)."""
        cfg = self.cfg
        t = per_graph(t, dims, "t")
        temb = self.time_mlp(timestep_embedding(t, cfg.d_model, cfg.time_max_period).to(dtype))  # (B, d)
        if cfg.noise_gate and alpha_bar_t is not None:
            alpha_bar_t = per_graph(alpha_bar_t, dims, "alpha_bar_t")
        return temb, noise_gate(cfg, alpha_bar_t, dtype)

    def precompute(self, node_feat: torch.Tensor, graph: torch.Tensor | HypergraphLayout, cue: torch.Tensor,
                   edge_batch: torch.Tensor | None = None, node_batch: torch.Tensor | None = None,
                   num_graphs: int | None = None) -> StaticCache:
        """The :class:`StaticCache` of node features (M, node_in_dim), graph and cues (E,)."""
        cfg = self.cfg
        layout, cue_emb = static_inputs(self.cue_mlp, cfg, node_feat, graph, cue, edge_batch, node_batch, num_graphs)
        edge_mod = tuple(layer.ada_edge(cue_emb) for layer in self.layers) \
            if cfg.cue_conditioning == "separable" else ()
        return StaticCache(layout, self.node_proj(node_feat), cue_emb, F.linear(cue_emb, self.cue_film.weight),
                           edge_mod)

    def forward(self, node_feat: torch.Tensor | None, graph: torch.Tensor | HypergraphLayout | None,
                x_t: torch.Tensor, cue: torch.Tensor | None, t: torch.Tensor, edge_batch: torch.Tensor | None = None,
                node_batch: torch.Tensor | None = None, alpha_bar_t: torch.Tensor | None = None,
                cache: StaticCache | None = None) -> torch.Tensor:
        """Predict u0_hat.

        Args:
            node_feat: (M, node_in_dim) node features (unused, may be None, with ``cache``).
            graph: a prebuilt :class:`HypergraphLayout` (preferred: build once per frame
                batch), or (E, V) global node ids with -1 dustbins (then ``edge_batch`` /
                ``node_batch`` give the graphs); with ``cache``: None or the cache's layout.
            x_t: (E,) diffusion state (mass of each hyperedge).
            cue: (E,) geometric cue z_e in [0, 1] (unused, may be None, with ``cache``).
            t: (B,) integer timesteps, one per graph.
            alpha_bar_t: (B,) cumulative signal level; required when ``noise_gate``.
            cache: :meth:`precompute` of the same node features, graph and cues.

        Returns:
            (E,) u0_hat, clipped to +-``output_clip``.
        """
        cfg = self.cfg
        if cache is not None:
            if graph is not None and graph is not cache.layout:
                raise DisposeInputError("graph is not the layout the cache was built on", field="graph",
                                        fix="pass graph=None or cache.layout")
            return self._step(cache, x_t, t, alpha_bar_t)
        if cfg.cue_conditioning == "separable":
            cache = self.precompute(node_feat, graph, cue, edge_batch, node_batch, int(t.reshape(-1).shape[0]))
            return self._step(cache, x_t, t, alpha_bar_t)
        layout = graph_layout(node_feat, graph, edge_batch, node_batch, int(t.reshape(-1).shape[0]))
        dims = {"M": layout.num_nodes, "E": layout.num_edges, "B": layout.num_graphs}
        check_shape(node_feat, f"M {cfg.node_in_dim}", dims, "node_feat")
        check_shape(x_t, "E", dims, "x_t")
        check_shape(cue, "E", dims, "cue")
        dtype = node_feat.dtype
        temb, gate = self._time_and_gate(t, alpha_bar_t, dtype, dims)
        if gate is None:
            gate = torch.ones(layout.num_graphs, 1, dtype=dtype, device=node_feat.device)
        cue_emb = embed_cue(self.cue_mlp, cue, cfg, dtype) * layout.per_edge(gate)  # (E, d)
        h_n = self.node_proj(node_feat) * layout.per_node(gate) + layout.per_node(temb)
        state = self.state_proj(x_t.to(dtype)[:, None])  # (E, d)
        gamma, beta = self.cue_film(cue_emb).chunk(2, -1)
        temb_e = layout.per_edge(temb)
        h_e = self.cue_norm(state + temb_e) * (1.0 + gamma) + beta
        return self._trunk(h_n, h_e, state, temb, temb_e + cue_emb, None, layout)

    def _step(self, cache: StaticCache, x_t: torch.Tensor, t: torch.Tensor,
              alpha_bar_t: torch.Tensor | None) -> torch.Tensor:
        """One call from the cache: only the (x_t, t)-dependent work."""
        layout = cache.layout
        dims = {"E": layout.num_edges, "B": layout.num_graphs}
        check_shape(x_t, "E", dims, "x_t")
        dtype = cache.node_proj.dtype
        t, alpha_bar_t = _shared_time(t, alpha_bar_t)
        if t.shape[0] == 1:  # one (t, alpha_bar) for all graphs (as in ddim_sample): (1, ...) rows broadcast
            dims["B"] = 1
        temb, gate = self._time_and_gate(t, alpha_bar_t, dtype, dims)
        temb_e = layout.per_edge(temb)
        state = torch.addcmul(self.state_proj.bias, x_t.to(dtype)[:, None], self.state_proj.weight[:, 0])  # (E, d)
        if gate is None:
            h_n = cache.node_proj + layout.per_node(temb)
            film, cue_emb = cache.cue_film + self.cue_film.bias, cache.cue_emb
        else:
            gate_e = layout.per_edge(gate)
            h_n = torch.addcmul(layout.per_node(temb), cache.node_proj, layout.per_node(gate))
            film, cue_emb = torch.addcmul(self.cue_film.bias, cache.cue_film, gate_e), cache.cue_emb * gate_e
        gamma, beta = film.chunk(2, -1)
        h_e = torch.addcmul(beta, self.cue_norm(state + temb_e), 1.0 + gamma)
        if self.cfg.cue_conditioning == "separable":
            mods = tuple(layer.edge_modulation(m, temb, gate, layout) for layer, m in zip(self.layers, cache.edge_mod))
            return self._trunk(h_n, h_e, state, temb, None, mods, layout)
        return self._trunk(h_n, h_e, state, temb, temb_e + cue_emb, None, layout)

    def _trunk(self, h_n: torch.Tensor, h_e: torch.Tensor, state: torch.Tensor, temb: torch.Tensor,
               cond_e: torch.Tensor | None, edge_mods: tuple[torch.Tensor, ...] | None,
               layout: HypergraphLayout) -> torch.Tensor:
        """Layers (state re-added before each), final norm, global attention, head, clip -> (E,)."""
        for i, layer in enumerate(self.layers):
            h_n, h_e = layer(h_n, h_e + state, temb, cond_e, layout, None if edge_mods is None else edge_mods[i])
        h_e = self.final_norm(h_e)
        if self.global_attention is not None:
            h_e = self.global_attention(h_e, layout)
        return self.head(h_n, h_e, layout).clamp(-self.cfg.output_clip, self.cfg.output_clip)


class DirectRegressionHead(HypergraphDenoiser):
    """The "direct regression" ablation: the same network called once, no diffusion.

    The state input is the uniform mass ``uniform_mass``, the time step 0 and the
    noise gate fully open (alpha_bar = 0), so the prediction depends on the node
    features and cues only.
    """

    def predict(self, node_feat: torch.Tensor, graph: torch.Tensor | HypergraphLayout, cue: torch.Tensor,
                edge_batch: torch.Tensor | None = None, node_batch: torch.Tensor | None = None) -> torch.Tensor:
        """(E,) u0_hat from node features (M, node_in_dim), graph and cues (E,)."""
        layout = graph if isinstance(graph, HypergraphLayout) else HypergraphLayout.build(
            graph, int(node_feat.shape[0]), edge_batch, node_batch)
        x_t = cue.new_full((layout.num_edges,), self.cfg.uniform_mass)
        t = torch.zeros(layout.num_graphs, dtype=torch.long, device=cue.device)
        return self(node_feat, layout, x_t, cue, t, alpha_bar_t=torch.zeros(layout.num_graphs, device=cue.device))

