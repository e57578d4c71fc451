"""Sparse multi-marginal log-domain Sinkhorn on a hyperedge list, with dustbins.

The assignment tensor X of a frame has one mode per view, each of size N_v + 1
(the last index is the view's dustbin). Only a pruned support of E hyperedges is
ever stored: ``edges`` (E, V) holds each edge's node index per view, or
``DUSTBIN`` (-1). The mode-v marginal of a node is the log-sum-exp of the scores
of the edges that contain it, computed by a grouped scatter over the flat edge
list, so one sweep costs O(V * E) time and O(E + B * V * S) memory
(S = max nodes per view + 1). The dense tensor is never formed
(see :mod:`dispose.assignment.sinkhorn_dense` for the dense reference).

Marginal modes (``SinkhornConfig.marginals``):

- ``"capacity"`` (release, default): with N padded slots (``capacity``), every
  real node has target mass 1/N and view v's dustbin (N - n_v + eps)/N, so each
  view holds (N + eps)/N in total. A view with 0 nodes (also a padding view of a
  frame with fewer cameras) is then a no-op, which makes padding exact.
- ``"unit"`` (paper, Def. 3): every real node has target mass 1; dustbins are
  unconstrained.

Before iterating, ``dustbin_prior`` x (number of dustbin entries) is added to
every edge's log-score, and (``fallback_edge``) an all-dustbin edge with
log-score ``dustbin_prior * V`` is appended to each frame that has none; it
absorbs the dustbin mass and is dropped from the output.

Frames with fewer than two non-empty views cannot hold a multi-view person: all
their mass goes to the dustbin (the release's rule, applied in both modes). Edges
of such a frame that touch a real node get the finite log-score ``LOG_ZERO``
in the output (so exp() is exactly 0 and no Inf appears), with zero gradient.

Numerics: float64 by default; finite inputs are clamped to +-``SCORE_LIMIT`` and
``|dustbin_prior|`` is at most ``DUSTBIN_PRIOR_LIMIT``; the
grouped log-sum-exp uses a detached per-group max shift and clamps the summed
exponentials at >= ``SUM_FLOOR`` before the log, so for finite inputs neither the
output nor its gradient is ever NaN or Inf.
Input log-scores of ``-inf`` mark excluded edges; they stay ``-inf``.

Kernels (``run_sinkhorn(kernel=...)``): the default ``"log"`` is the log-domain
sweep above, run in numpy over pre-sorted group segments for CPU scores that need no
gradient (:mod:`dispose.assignment.sinkhorn_host`: the same shifts, floor and order,
~3x less dispatch than eager ATen) and in torch otherwise. Opt-in (ours, for CPU
latency; docs/benchmarks.md): ``"auto"`` / ``"torch"`` run the sweeps in the exp domain
(:mod:`dispose.assignment.sinkhorn_exp`: 4 array calls per view update; numpy for float64
on the CPU with ``"auto"``) and keep the
result only when a per-call bound proves every mass stayed a normal float, which
makes it equal to the log-domain sweep up to rounding; otherwise (extreme scores)
the log-domain sweep runs. The default stays in the log domain, as the project's
numerics rule asks. Plans are built with numpy on the host.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Sequence

import numpy as np
import torch

from dispose.assignment.sinkhorn_exp import (
    ExpTables,
    build_exp_tables,
    exp_domain_projection,
)
from dispose.assignment.sinkhorn_host import SegmentTables, build_segment_tables, host_log_sweeps
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.checks import check_choice
from dispose.errors import DisposeInputError

MARGINAL_MODES = ("capacity", "unit")
# run_sinkhorn kernels: "log" (default) = log domain only (numpy on CPU without autograd, else torch);
# opt-in (ours): "auto" = exp domain where provably exact (numpy on CPU float64, else torch), else
# log domain; "torch" = the same, torch only.
KERNELS = ("auto", "torch", "log")
# Dtypes the projection computes in: the +-SCORE_LIMIT clamp and the log-domain floors need at least float32.
COMPUTE_DTYPES = (torch.float32, torch.float64)
# Output log-score of edges that cannot carry mass (frames with < 2 non-empty views);
# exp(LOG_ZERO) == 0 in float32 and float64.
LOG_ZERO = -1.0e4
# Floor on a group's sum of shifted exponentials before the log (release: 1e-30).
SUM_FLOOR = 1e-30
# Minimum number of non-empty views for a frame to hold a person (release sinkhorn.py).
MIN_NONEMPTY_VIEWS = 2
# Finite input log-scores are clamped to +-SCORE_LIMIT (exp is 0 or overflows far earlier),
# so that sums of scores and updates can never overflow to +-inf.
SCORE_LIMIT = 1.0e6
# ours: |dustbin_prior| is bounded like the scores: the prior is added after the clamp (up to V times per
# edge), and beyond ~1e16 (float64) the numpy, torch and dense sweeps disagree, at 3e38 (float32) or 1e308
# (float64) it overflows to NaN, at -1e300 (float32) dustbin edges become excluded (-inf) edges.
DUSTBIN_PRIOR_LIMIT = SCORE_LIMIT


@dataclass(frozen=True)
class SinkhornConfig:
    """Settings of the Stage I projection Pi_S.

    Attributes:
        num_iters: sweeps for the GT encoding and the final projection of sampling
            (release: ``skh_iterations = 4``; paper: L = 4).
        num_iters_step: sweeps for every other projection: forward corruption,
            training prediction, initial state, self-correction, per-step projection
            (release: ``max(1, L // 2) = 2``; paper: 4).
        capacity: padded slot count N of the capacity marginals (release: 10).
        dustbin_prior: alpha added per dustbin entry (release: configs/task/pose.yaml 0.6607);
            at most ``DUSTBIN_PRIOR_LIMIT`` in magnitude.
        dustbin_eps_mass: extra dustbin mass eps (release: ``_DUST_EPS_MASS = 1e-3``).
        marginals: ``"capacity"`` (release) or ``"unit"`` (paper Def. 3).
        fallback_edge: append an all-dustbin edge per frame (release: True).
    """

    num_iters: int = 4  # release: skh_iterations
    num_iters_step: int = 2  # release: max(1, skh_iterations // 2); paper: 4
    capacity: int = 10  # release: N = 10 padded slots
    dustbin_prior: float = 0.6607  # release: configs/task/pose.yaml
    dustbin_eps_mass: float = 1e-3  # release: sinkhorn.py _DUST_EPS_MASS
    marginals: str = "capacity"  # release; paper: "unit"
    fallback_edge: bool = True  # release

    def __post_init__(self) -> None:
        check_choice(self.marginals, MARGINAL_MODES, "marginals", "marginal mode")
        for name in ("num_iters", "num_iters_step", "capacity"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise DisposeInputError(f"{name} must be an integer, got {value!r}", field=name,
                                        fix="use the release's 4 sweeps, 2 per step and capacity 10")
        if self.num_iters < 0 or self.num_iters_step < 0:
            raise DisposeInputError("iteration counts must be >= 0", field="num_iters", fix="use 4 and 2")
        if self.capacity < 1:
            raise DisposeInputError("capacity must be >= 1", field="capacity", fix="use 10")
        if not (math.isfinite(float(self.dustbin_prior)) and abs(self.dustbin_prior) <= DUSTBIN_PRIOR_LIMIT):
            raise DisposeInputError(f"dustbin_prior must be finite with |dustbin_prior| <= {DUSTBIN_PRIOR_LIMIT:g}, "
                                    f"got {self.dustbin_prior!r}", field="dustbin_prior",
                                    fix="use the release's 0.6607 (or 0 for none)")
        if not (math.isfinite(float(self.dustbin_eps_mass)) and self.dustbin_eps_mass >= 0):
            raise DisposeInputError(f"dustbin_eps_mass must be finite and >= 0, got {self.dustbin_eps_mass!r}",
                                    field="dustbin_eps_mass", fix="use the release's 1e-3")

    def with_sweeps(self, num_iters: int) -> SinkhornConfig:
        """These settings with L = ``num_iters`` sweeps for the final projection and the release's
        ``max(1, L // 2)`` for every other one."""
        return replace(self, num_iters=int(num_iters), num_iters_step=max(1, int(num_iters) // 2))

    @classmethod
    def paper(cls) -> SinkhornConfig:
        """Paper settings: unit marginals, free dustbins, L = 4 everywhere, no dustbin prior."""
        return cls(num_iters=4, num_iters_step=4, marginals="unit", dustbin_prior=0.0)


@dataclass(frozen=True)
class EdgeSupport:
    """The hyperedge support of B frames, flattened.

    Attributes:
        edges: (E, V) long, node index within each view or ``DUSTBIN`` (-1). Frames
            with fewer cameras are padded with dustbin columns (and 0 nodes).
        num_nodes: (B, V) long, real node count of every frame and view.
        edge_batch: (E,) long, frame of every edge, in 0..B-1.
    """

    edges: torch.Tensor
    num_nodes: torch.Tensor
    edge_batch: torch.Tensor

    @staticmethod
    def create(edges: torch.Tensor, num_nodes: Sequence[int] | torch.Tensor,
               edge_batch: torch.Tensor | None = None) -> EdgeSupport:
        """Validate and build a support.

        Args:
            edges: (E, V) integer node indices, -1 for the dustbin.
            num_nodes: V real node counts (one frame) or a (B, V) integer tensor.
            edge_batch: (E,) frame of each edge; ``None`` means all edges in frame 0.

        Raises:
            DisposeInputError: on a wrong shape or an index outside [-1, num_nodes).
        """
        if not isinstance(edges, torch.Tensor) or edges.dim() != 2 or edges.is_floating_point():
            raise DisposeInputError(f"edges must be an (E, V) integer tensor, got {_describe(edges)}",
                                    field="edges", fix="pass node indices per view with -1 for the dustbin")
        edges = edges.long()
        device = edges.device
        if edges.shape[1] == 0:
            raise DisposeInputError("edges have no view column (V = 0)", field="edges", fix="pass an (E, V) table, V >= 1")
        try:
            raw = np.asarray(num_nodes.cpu() if isinstance(num_nodes, torch.Tensor) else num_nodes)
        except (TypeError, ValueError) as e:
            raise DisposeInputError(f"num_nodes is not numeric ({e})", field="num_nodes",
                                    fix="give one integer count per view") from None
        if not np.issubdtype(raw.dtype, np.number) or np.issubdtype(raw.dtype, np.complexfloating) or \
                (raw.size and not (np.isfinite(raw).all() and np.array_equal(raw, np.round(raw)))):
            raise DisposeInputError(f"num_nodes must be integer counts, got {raw.tolist()!r:.80}", field="num_nodes",
                                    fix="give one integer count per view")
        counts = torch.as_tensor(raw.astype(np.int64), device=device)
        if counts.dim() == 1:
            counts = counts[None]
        if counts.dim() != 2 or counts.shape[1] != edges.shape[1]:
            raise DisposeInputError(f"num_nodes must have V={edges.shape[1]} entries per frame, "
                                    f"got shape {tuple(counts.shape)}", field="num_nodes",
                                    fix="give one count per view (pad missing views with 0)")
        counts_np = counts.cpu().numpy()  # the checks run on host copies (numpy: cheap on small arrays)
        if (counts_np < 0).any():
            raise DisposeInputError("node counts must be >= 0", field="num_nodes", fix="count real nodes")
        B = counts.shape[0]
        if edge_batch is None:
            if B != 1:
                raise DisposeInputError(f"{B} frames need an edge_batch", field="edge_batch",
                                        fix="pass the frame index of every edge")
            edge_batch = torch.zeros(edges.shape[0], dtype=torch.long, device=device)
        edge_batch = torch.as_tensor(edge_batch, device=device)
        if edge_batch.is_floating_point() or edge_batch.is_complex() or edge_batch.dtype == torch.bool:
            raise DisposeInputError(f"edge_batch must hold integer frame indices, got {edge_batch.dtype}",
                                    field="edge_batch", fix="pass a long tensor: the frame of every edge")
        edge_batch = edge_batch.long()
        if edge_batch.shape != (edges.shape[0],):
            raise DisposeInputError(f"edge_batch must have shape ({edges.shape[0]},), got "
                                    f"{tuple(edge_batch.shape)}", field="edge_batch", fix="one frame per edge")
        if edges.shape[0]:
            batch_np, edges_np = edge_batch.cpu().numpy(), edges.detach().cpu().numpy()
            if ((batch_np < 0) | (batch_np >= B)).any():
                raise DisposeInputError(f"edge_batch must lie in 0..{B - 1}", field="edge_batch",
                                        fix="index the rows of num_nodes")
            limit = counts_np[batch_np] if B > 1 else counts_np  # (E, V) or (1, V)
            bad = (edges_np < DUSTBIN) | (edges_np >= limit)
            if bad.any():
                e, v = (int(i) for i in np.argwhere(bad)[0])
                raise DisposeInputError(
                    f"edge {e} has node {int(edges_np[e, v])} in view {v}, which has "
                    f"{int(counts_np[batch_np[e], v])} nodes",
                    field="edges", fix="use indices 0..num_nodes[v]-1 or -1 for the dustbin")
        return EdgeSupport(edges, counts, edge_batch)

    @staticmethod
    def from_hypergraphs(graphs: Sequence[Hypergraph]) -> EdgeSupport:
        """Stack the supports of several frames (padding missing views with dustbins)."""
        if not graphs:
            raise DisposeInputError("no hypergraphs given", field="graphs", fix="pass at least one frame")
        V = max(g.num_views for g in graphs)
        rows, counts, batch = [], [], []
        for b, g in enumerate(graphs):
            pad = V - g.num_views
            rows.append(torch.nn.functional.pad(g.edges.long(), (0, pad), value=DUSTBIN))
            counts.append(list(g.num_nodes) + [0] * pad)
            batch.append(torch.full((g.num_edges,), b, dtype=torch.long, device=g.edges.device))
        return EdgeSupport.create(torch.cat(rows), torch.tensor(counts, device=rows[0].device), torch.cat(batch))

    @property
    def num_frames(self) -> int:
        return int(self.num_nodes.shape[0])

    @property
    def num_views(self) -> int:
        return int(self.edges.shape[1])

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])


@dataclass(frozen=True)
class SinkhornPlan:
    """Precomputed group indices and targets of one support (reuse it across projections).

    Edges are the E input edges followed by F appended fallback edges (E' = E + F).
    Groups are (frame, slot) pairs, id = frame * S + slot, slot S - 1 = the dustbin.

    Attributes:
        num_edges: E.
        groups: V tensors (E',) long, the group of every edge in each view.
        num_groups: G = B * S.
        target: (V, G) float64, log target mass of every group (0 where unconstrained).
        mask: (V, G) float64, 1 where the group's marginal is enforced, else 0.
        prior: (E',) float64, dustbin prior added to the edges' log-scores.
        dead: (E',) bool, edges that carry no mass (a real node in a frame with
            fewer than two non-empty views).
        normalises_all_first: every live edge lies in an enforced group of view 0 (capacity mode).

    Built on first use (score-independent, cached): ``exp``, the tables of the opt-in
    exp-domain kernel (:mod:`dispose.assignment.sinkhorn_exp`), and ``host``, the segment
    tables of the numpy log-domain sweep (:mod:`dispose.assignment.sinkhorn_host`;
    ``None`` for a plan off the CPU).
    """

    num_edges: int
    groups: tuple[torch.Tensor, ...]
    num_groups: int
    target: torch.Tensor
    mask: torch.Tensor
    prior: torch.Tensor
    dead: torch.Tensor
    normalises_all_first: bool

    def _host_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(groups (V, E'), target (V, G), mask (V, G)) as host numpy arrays."""
        return (torch.stack(self.groups).cpu().numpy(), self.target.cpu().numpy(), self.mask.cpu().numpy())

    @cached_property
    def exp(self) -> ExpTables:
        groups, target, mask = self._host_arrays()
        return build_exp_tables(groups, self.num_groups, target, mask, self.prior.cpu().numpy(),
                                self.dead.cpu().numpy(), self.num_edges, self.target.device,
                                normalises_all_first=self.normalises_all_first, log_zero=LOG_ZERO)

    @cached_property
    def host(self) -> SegmentTables | None:
        return build_segment_tables(*self._host_arrays()) if self.target.device.type == "cpu" else None


def build_plan(support: EdgeSupport, cfg: SinkhornConfig = SinkhornConfig()) -> SinkhornPlan:
    """Precompute everything of the projection that does not depend on the scores.

    Built with numpy on the host (a few dozen calls on small integer arrays, much cheaper
    than eager ATen), then moved to the support's device.
    """
    device = support.edges.device
    edges, counts, batch = (t.detach().cpu().numpy() for t in (support.edges, support.num_nodes, support.edge_batch))
    B, V = counts.shape
    max_n = int(counts.max()) if counts.size else 0
    if cfg.marginals == "capacity" and max_n > cfg.capacity:
        raise DisposeInputError(f"a view has {max_n} nodes but capacity is {cfg.capacity}",
                                field="capacity", fix="raise SinkhornConfig.capacity to the max nodes per view")
    alive = (counts > 0).sum(1) >= MIN_NONEMPTY_VIEWS  # (B,)
    n_dust = (edges == DUSTBIN).sum(1)  # (E,)
    if cfg.fallback_edge:
        has_dust_edge = np.zeros(B, dtype=bool)
        has_dust_edge[batch[n_dust == V]] = True
        fb_frames = np.flatnonzero(~has_dust_edge)
        F = fb_frames.size
        edges = np.concatenate([edges, np.full((F, V), DUSTBIN, dtype=edges.dtype)])
        batch = np.concatenate([batch, fb_frames.astype(batch.dtype)])
        n_dust = np.concatenate([n_dust, np.full(F, V, dtype=n_dust.dtype)])
    prior = cfg.dustbin_prior * n_dust.astype(np.float64)  # (E',)
    dead = ~alive[batch] & (n_dust < V)  # (E',)

    S = max_n + 1
    slots = np.where(edges == DUSTBIN, S - 1, edges)
    groups = np.ascontiguousarray((batch[:, None] * S + slots).T)  # (V, E')
    # per-group tables (B, V, S): slots 0..n-1 real nodes, S - 1 the dustbin (never a real slot)
    real = np.arange(S) < counts[..., None]
    live = (real & alive[:, None, None]).astype(np.float64)
    if cfg.marginals == "capacity":
        N = float(cfg.capacity)
        target = live * -math.log(N)
        dust_t = np.log((N - counts + cfg.dustbin_eps_mass) / N)
        target[..., S - 1] = np.where(alive[:, None], dust_t, 0.0)  # dead frame: all mass (log 1) to the dustbin
        live[..., S - 1] = 1.0
    else:  # unit: real nodes log 1, free dustbins
        target = np.zeros_like(live)
    target = np.ascontiguousarray(target.transpose(1, 0, 2).reshape(V, B * S))
    mask = np.ascontiguousarray(live.transpose(1, 0, 2).reshape(V, B * S))

    def dev(a: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(a)
        return t if device.type == "cpu" else t.to(device)
    return SinkhornPlan(num_edges=support.num_edges, groups=tuple(dev(groups).unbind(0)), num_groups=B * S,
                        target=dev(target), mask=dev(mask), prior=dev(prior), dead=dev(dead),
                        normalises_all_first=cfg.marginals == "capacity")


def group_logsumexp(x: torch.Tensor, index: torch.Tensor, num_groups: int,
                    _buffers: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Log-sum-exp of ``x`` (E,) per group ``index`` (E,) -> (num_groups,), NaN-free.

    Uses a detached per-group max shift; empty or all ``-inf`` groups give
    ``log(SUM_FLOOR)`` instead of ``-inf``. ``_buffers`` = (a -inf and a zero (num_groups,)
    tensor), reused across calls (they are not modified).
    """
    log_sum, m = group_shifted_log_sums(x, index, num_groups, _buffers)
    return log_sum + m


def group_shifted_log_sums(x: torch.Tensor, index: torch.Tensor, num_groups: int,
                           _buffers: tuple[torch.Tensor, torch.Tensor] | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`group_logsumexp` in two parts, (num_groups,) each: ``log(max(sum exp(x - m), SUM_FLOOR))``
    and the detached finite per-group max shift ``m`` (0 for empty or all ``-inf`` groups)."""
    if _buffers is None:
        _buffers = (torch.full((num_groups,), -math.inf, dtype=x.dtype, device=x.device),
                    torch.zeros(num_groups, dtype=x.dtype, device=x.device))
    neg_inf, zeros = _buffers
    m = neg_inf.scatter_reduce(0, index, x.detach(), reduce="amax", include_self=True).nan_to_num_(neginf=0.0)
    s = zeros.scatter_add(0, index, torch.exp(x - m.index_select(0, index)))
    return torch.log(s.clamp(min=SUM_FLOOR)), m


def run_sinkhorn(plan: SinkhornPlan, log_scores: torch.Tensor, num_iters: int,
                 dtype: torch.dtype = torch.float64, kernel: str = "log") -> torch.Tensor:
    """Project log-scores (E,) with ``num_iters`` sweeps; returns projected log-scores (E,) in ``dtype``.

    ``kernel="log"`` (default): the log-domain sweeps; they run in numpy
    (:mod:`dispose.assignment.sinkhorn_host`, same values up to rounding) for CPU scores that
    need no gradient, else in torch. Opt-in: ``"auto"`` runs the exp-domain
    kernel (numpy for float64 on CPU, else torch; ``"torch"``: torch always) and keeps its result
    where the bound of :mod:`dispose.assignment.sinkhorn_exp` proves it equal (up to rounding) to
    the log-domain sweep, else runs the log domain. Same values and gradients.
    """
    check_choice(kernel, KERNELS, "kernel")
    if dtype not in COMPUTE_DTYPES:
        raise DisposeInputError(f"the Sinkhorn projection runs in float32 or float64, not {dtype}", field="dtype",
                                fix="pass dtype=torch.float64 (the default) or torch.float32")
    if log_scores.shape != (plan.num_edges,):
        raise DisposeInputError(f"log_scores must have shape ({plan.num_edges},), got {tuple(log_scores.shape)}",
                                field="log_scores", fix="one score per hyperedge")
    out = None if kernel == "log" else exp_domain_projection(plan.exp, log_scores, num_iters, dtype,
                                                              allow_numpy=kernel == "auto")
    if out is not None:
        return out
    u0 = start_scores(plan, log_scores, dtype)
    # cheap tests first: plan.host builds its tables on first use, which training never needs
    on_host = (kernel != "torch" and not u0.requires_grad and u0.device.type == "cpu"
               and plan.host is not None)
    if on_host:
        u = torch.from_numpy(host_log_sweeps(plan.host, u0.numpy(), num_iters, SUM_FLOOR))
    else:
        u = log_domain_sweeps(plan, u0, num_iters)
    return u[: plan.num_edges].masked_fill(plan.dead[: plan.num_edges], LOG_ZERO)


def start_scores(plan: SinkhornPlan, log_scores: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Validated start log-scores (E',): clamped inputs, fallback edges, dustbin prior, dead edges -inf."""
    if bool((torch.isnan(log_scores) | (log_scores == math.inf)).any()):
        raise DisposeInputError("log_scores contain NaN or +inf", field="log_scores",
                                fix="pass finite scores (-inf excludes an edge)")
    E_all = plan.prior.shape[0]
    u = log_scores.to(dtype).clamp(-SCORE_LIMIT, SCORE_LIMIT).masked_fill(log_scores == -math.inf, -math.inf)
    u = torch.cat([u, log_scores.new_zeros(E_all - plan.num_edges, dtype=dtype)])
    return (u + plan.prior.to(dtype)).masked_fill(plan.dead, -math.inf)


def log_domain_sweeps(plan: SinkhornPlan, u: torch.Tensor, num_iters: int) -> torch.Tensor:
    """``num_iters`` log-domain sweeps from start scores u (E',), one view at a time (Gauss-Seidel)."""
    dtype = u.dtype
    target, mask = plan.target.to(dtype).unbind(0), plan.mask.to(dtype).unbind(0)  # V x (G,)
    buffers = (torch.full((plan.num_groups,), -math.inf, dtype=dtype, device=u.device),
               torch.zeros(plan.num_groups, dtype=dtype, device=u.device))
    if dtype != torch.float64:
        return _shifted_log_domain_sweeps(plan, u, num_iters, target, mask, buffers)
    for _ in range(num_iters):
        for v, g in enumerate(plan.groups):
            # (G,) target - marginal where enforced, else 0 (target is 0 there); always finite
            lse = group_logsumexp(u, g, plan.num_groups, buffers)
            delta = torch.addcmul(target[v], lse, mask[v], value=-1.0)
            u = u + delta.index_select(0, g)
    return u


def _shifted_log_domain_sweeps(plan: SinkhornPlan, u: torch.Tensor, num_iters: int, target: Sequence[torch.Tensor],
                               mask: Sequence[torch.Tensor], buffers: tuple[torch.Tensor, torch.Tensor]
                               ) -> torch.Tensor:
    """The sweeps of :func:`log_domain_sweeps` as the host sweep computes them: ``u = (u - m) + (target - log s)``
    on enforced groups, without forming ``log s + m``. The same map and gradient; used in float32, where
    rounding ``log s + m`` near the +-``SCORE_LIMIT`` clamp (ulp(1e6) = 0.06) cost ~0.6 % of a node's mass.
    (float64 keeps :func:`log_domain_sweeps`' order of operations, so its values stay bit-identical.)"""
    for _ in range(num_iters):
        for v, g in enumerate(plan.groups):
            log_sum, shift = group_shifted_log_sums(u, g, plan.num_groups, buffers)
            rest = torch.addcmul(target[v], log_sum, mask[v], value=-1.0)  # (G,) target - log s if enforced, else 0
            u = (u - (shift * mask[v]).index_select(0, g)) + rest.index_select(0, g)
    return u


def sparse_sinkhorn(log_scores: torch.Tensor, edges: torch.Tensor, num_nodes: Sequence[int] | torch.Tensor,
                    num_iters: int, *, edge_batch: torch.Tensor | None = None, marginals: str = "capacity",
                    capacity: int | None = None, dustbin_prior: float | None = None,
                    dustbin_eps_mass: float | None = None,
                    fallback_edge: bool = True, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Multi-marginal Sinkhorn projection of hyperedge log-scores (see the module docstring).

    Args:
        log_scores: (E,) unconstrained log-scores (any float dtype; ``-inf`` excludes an edge).
        edges: (E, V) node index within each view, ``-1`` for the dustbin.
        num_nodes: V real node counts, or (B, V) when batching B frames (pad views with 0).
        num_iters: L full sweeps over the views.
        edge_batch: (E,) frame of each edge (required when B > 1).
        marginals: ``"capacity"`` (release) or ``"unit"`` (paper).
        capacity, dustbin_prior, dustbin_eps_mass: padded slot count N, alpha per dustbin entry and
            extra dustbin mass; ``None`` takes :class:`SinkhornConfig`'s (the release's 10, 0.6607, 1e-3).
        fallback_edge: append an all-dustbin edge to frames without one (dropped from the output).
        dtype: computation and output dtype.

    Returns:
        (E,) projected log-scores; ``exp`` gives masses (<= 1/N in capacity mode).
        Edges of frames with < 2 non-empty views that touch a real node get ``LOG_ZERO``.

    >>> edges = torch.tensor([[0, 0], [0, -1], [-1, 0]])
    >>> x = sparse_sinkhorn(torch.zeros(3), edges, [1, 1], 50, marginals="unit", dustbin_prior=0.0).exp()
    >>> [round(float(v), 3) for v in x]  # x1 + x2 = x1 + x3 = 1 with x = (ab, a, b): a = b = 0.618
    [0.382, 0.618, 0.618]
    """
    if not isinstance(log_scores, torch.Tensor) or not log_scores.is_floating_point():
        raise DisposeInputError(f"log_scores must be a float torch tensor, got {_describe(log_scores)}",
                                field="log_scores", fix="pass torch.as_tensor(scores, dtype=torch.float64)")
    given = {"capacity": capacity, "dustbin_prior": dustbin_prior, "dustbin_eps_mass": dustbin_eps_mass}
    cfg = SinkhornConfig(num_iters=num_iters, marginals=marginals, fallback_edge=fallback_edge,
                         **{k: v for k, v in given.items() if v is not None})
    plan = build_plan(EdgeSupport.create(edges, num_nodes, edge_batch), cfg)
    return run_sinkhorn(plan, log_scores, num_iters, dtype)


def _describe(x: object) -> str:
    if isinstance(x, torch.Tensor):
        return f"{x.dtype} tensor of shape {tuple(x.shape)}"
    return type(x).__name__
