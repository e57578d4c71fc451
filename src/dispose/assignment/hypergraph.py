"""Build the pruned multi-view correspondence hypergraph of one frame.

Nodes are 2D candidates: root candidates (J = 1) or whole 2D poses (J = 15), in
original-image pixels with per-joint confidences. A hyperedge is a V-tuple with
one node or the dustbin per view (see :mod:`dispose.assignment.types`).

The Cartesian product over views is never enumerated (release:
``src/models/assignment/graph.py`` enumerates it in chunks and prunes). Instead:

1. **Pairwise compatibility** for every view pair ``u < v`` and node pair
   ``(i, j)``: weighted 2-ray midpoint triangulation per joint (weights = scores),
   reprojection with the full distortion model, score-weighted mean squared
   error over both views and all joints seen in both. Compatible if the error is
   ``<= pairwise threshold`` (release: ``pixel_threshold * V^2``; ``"scaled"``
   mode: ``pixel_threshold * pairwise_scale``). A pair that shares no confident
   joint cannot be refuted and counts as compatible. Cost O(V^2 N^2 J).
2. **Growth**: partial tuples over views ``0..v-1`` are extended with the dustbin
   or with any node of view ``v`` compatible with *all* their real members
   (bitmask gathers), so only pairwise-consistent tuples ever exist.
3. **Full test** of every tuple with >= 2 real nodes: weighted midpoint of all
   its rays per joint, reprojection into its views, per-view squared errors with
   weights zeroed behind the camera, ``d_geom = sum w e / sum w`` over views and
   joints; kept if ``d_geom <= pixel_threshold``.

Every node also gets a singleton edge (always kept); singletons come first, in
global node order, so edge ``i < M`` is the singleton of global node ``i``.
Nodes whose scores are all zero (or not finite) take part in no multi-view edge.

The support is exponential in V by nature: a person seen in ``m`` views has
``2^m - m - 1`` consistent multi-view sub-edges (2^31 for the 31-camera dome).
When the partial tuples would exceed ``max_edges`` the builder warns, sets
``truncated`` and regrows with *dominant extension*: a partial tuple with >= 2
real nodes takes, in each later view, only its best compatible node (lowest
summed pair error) if that node's mean pair error with the members is at most
``dominant_scale * pixel_threshold``, else the dustbin; tuples with <= 1 real node branch
exactly. Each person then yields about one edge per choice of its first two
views, grown to every later view that sees it, so the support is O(M^2) for M
nodes instead of exponential; if it still exceeds ``max_edges``, the tuples with
the lowest mean pairwise error are kept (those with <= 1 real node always).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import torch

from dispose.assignment.cues import CueConfig, edge_cues
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.checks import check_shape
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, project_points
from dispose.geometry.cameras import MIN_DEPTH_MM
from dispose.geometry.triangulation import MIDPOINT_TIKHONOV

PAIRWISE_MODES = ("release", "scaled")
# Bitmask growth packs one view's nodes into an int64 (sign bit unused).
MAX_BITMASK_NODES = 62
# Elements (rays x joints) processed per chunk in the pairwise and full tests.
CHUNK_ELEMENTS = 1 << 18


@dataclass(frozen=True)
class HypergraphConfig:
    """Pruning thresholds and caps of :func:`build_hypergraph`."""

    pixel_threshold: float = 4096.0  # release: HGDiffusion.yaml px_threshold 64 -> 64^2 px^2 (full test)
    pairwise_mode: str = "release"  # release: pairwise threshold pixel_threshold * V^2; "scaled": * pairwise_scale
    pairwise_scale: float = 4.0  # ours: scaled pre-filter = 2x the RMS of the full test
    max_edges: int = 200_000  # ours: cap on partial tuples (multi-view edges), warn + truncated when hit
    dominant_scale: float = 0.25  # ours: truncated growth only adds nodes with mean pair error <= this * pixel_threshold
    lam: float = CueConfig.lam  # release: edge_cues.py
    singleton_cue: float = CueConfig.singleton_cue  # release: edge_cues.py

    def pairwise_threshold(self, num_views: int) -> float:
        """Threshold (px^2) of the 2-view pre-filter for a rig of ``num_views`` cameras."""
        if self.pairwise_mode == "release":
            return self.pixel_threshold * num_views ** 2
        if self.pairwise_mode == "scaled":
            return self.pixel_threshold * self.pairwise_scale
        raise DisposeInputError(f"unknown pairwise_mode {self.pairwise_mode!r}", field="pairwise_mode",
                                fix=f"use one of {PAIRWISE_MODES}")


@dataclass(frozen=True)
class _Nodes:
    """Nodes padded per view; slot ``N`` (the last) is the dustbin with zero weight."""

    uv: torch.Tensor  # (V, N+1, J, 2) px
    w: torch.Tensor  # (V, N+1, J) scores, 0 where missing
    rays: torch.Tensor  # (V, N+1, J, 3) unit world directions
    valid: torch.Tensor  # (V, N+1) bool, node may join multi-view edges
    counts: tuple[int, ...]

    @property
    def dust(self) -> int:
        return int(self.uv.shape[1]) - 1


def weighted_midpoint(origins: torch.Tensor, dirs: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Weighted least-squares point closest to R rays, for a batch B of ray bundles.

    Same objective as :func:`dispose.geometry.triangulate_midpoint` (Tikhonov 1e-6), but
    with per-ray origins and without (R, B, 3, 3) temporaries.

    Args:
        origins: (R, B, 3) mm (broadcastable); dirs: (R, B, 3) unit; w: (R, B) >= 0.

    Returns:
        (B, 3) mm.
    """
    origins = origins.expand_as(dirs)
    wd = w[..., None] * dirs
    eye = torch.eye(3, dtype=dirs.dtype, device=dirs.device)
    A = (w.sum(0) + MIDPOINT_TIKHONOV)[:, None, None] * eye - torch.einsum("rbi,rbj->bij", wd, dirs)
    b = (w[..., None] * origins).sum(0) - (wd * (dirs * origins).sum(-1, keepdim=True)).sum(0)
    return torch.linalg.solve(A, b[..., None])[..., 0]


def _prepare_nodes(cams: Cameras, node_uv: Sequence, node_score: Sequence) -> _Nodes:
    V = cams.num_views
    if len(node_uv) != V or len(node_score) != V:
        raise DisposeInputError(f"got {len(node_uv)} node_uv and {len(node_score)} node_score lists for {V} cameras",
                                field="node_uv", fix="pass one (N_v, J, 2) array and one (N_v, J) array per camera")
    dims: dict[str, int] = {}
    uvs, ws = [], []
    for v in range(V):
        uv = torch.as_tensor(node_uv[v], dtype=cams.dtype)
        s = torch.as_tensor(node_score[v], dtype=cams.dtype)
        shared = {"J": dims["J"]} if "J" in dims else {}
        check_shape(uv, "N J 2", shared, f"node_uv[{v}]")
        dims["J"] = shared["J"]
        check_shape(s, f"{uv.shape[0]} J", dims, f"node_score[{v}]")
        ok = torch.isfinite(uv).all(-1) & torch.isfinite(s)
        uvs.append(torch.where(ok[..., None], uv, torch.zeros_like(uv)))
        ws.append(torch.where(ok, s.clamp(min=0), torch.zeros_like(s)))
    J = dims.get("J", 1)
    counts = tuple(int(u.shape[0]) for u in uvs)
    n = max(counts, default=0)
    uv_pad = torch.zeros(V, n + 1, J, 2, dtype=cams.dtype)
    w_pad = torch.zeros(V, n + 1, J, dtype=cams.dtype)
    for v in range(V):
        uv_pad[v, : counts[v]] = uvs[v]
        w_pad[v, : counts[v]] = ws[v]
    rays = cams.pixels_to_rays(uv_pad)
    return _Nodes(uv=uv_pad, w=w_pad, rays=rays, valid=w_pad.sum(-1) > 0, counts=counts)


def _pair_errors(cams: Cameras, nodes: _Nodes, ia: torch.Tensor, ib: torch.Tensor) -> torch.Tensor:
    """(Q, N, N) score-weighted mean squared 2-view error (px^2) of every node pair of view pairs (ia, ib).

    0 where the two nodes share no confident joint (cannot be refuted).
    """
    n = nodes.dust
    J = nodes.uv.shape[2]
    Q = ia.numel()
    C = cams.centers()
    da = nodes.rays[ia, :n, None].expand(Q, n, n, J, 3)
    db = nodes.rays[ib, None, :n].expand(Q, n, n, J, 3)
    wa = nodes.w[ia, :n, None].expand(Q, n, n, J)
    wb = nodes.w[ib, None, :n].expand(Q, n, n, J)
    both = (wa > 0) & (wb > 0)
    wa, wb = wa * both, wb * both
    origins = torch.stack([C[ia], C[ib]])[:, :, None, None, None, :]  # (2, Q, 1, 1, 1, 3)
    X = weighted_midpoint(origins.expand(2, Q, n, n, J, 3).reshape(2, -1, 3),
                          torch.stack([da, db]).reshape(2, -1, 3),
                          torch.stack([wa, wb]).reshape(2, -1) + (~both).reshape(1, -1))  # (Q*n*n*J, 3)
    X = X.reshape(Q, -1, 3)
    err = []
    for idx, side in ((ia, 0), (ib, 1)):
        proj, _ = project_points(X, cams.K[idx], cams.R[idx], cams.t[idx], cams.dist[idx])
        obs = nodes.uv[idx, :n, None] if side == 0 else nodes.uv[idx, None, :n]
        err.append(((proj.reshape(Q, n, n, J, 2) - obs) ** 2).sum(-1))
    num = (wa * err[0] + wb * err[1]).sum(-1)
    den = (wa + wb).sum(-1)
    return torch.where(den > 0, num / den.clamp(min=1e-12), torch.zeros_like(num))


@dataclass(frozen=True)
class _Pairwise:
    """Pairwise pre-filter, ``[u, v, i, j]`` for node i of view u and node j of view v, u < v.

    Row ``N`` (the dustbin) is compatible with everything at error 0; invalid nodes with nothing.
    """

    compat: torch.Tensor  # (V, V, N+1, N) bool
    error: torch.Tensor  # (V, V, N+1, N) px^2


def pairwise_compatibility(cams: Cameras, nodes: _Nodes, threshold: float) -> _Pairwise:
    """2-view midpoint test of every node pair of every view pair ``u < v`` (see the module docstring)."""
    V, n = cams.num_views, nodes.dust
    compat = torch.zeros(V, V, n + 1, n, dtype=torch.bool)
    compat[:, :, n] = True
    error = torch.zeros(V, V, n + 1, n, dtype=cams.dtype)
    if n == 0 or V < 2:
        return _Pairwise(compat, error)
    ia, ib = torch.triu_indices(V, V, offset=1)
    per_pair = max(1, CHUNK_ELEMENTS // (n * n * nodes.uv.shape[2]))
    for s in range(0, ia.numel(), per_pair):
        a, b = ia[s:s + per_pair], ib[s:s + per_pair]
        err = _pair_errors(cams, nodes, a, b)
        ok = (err <= threshold) & nodes.valid[a, :n, None] & nodes.valid[b, None, :n]
        compat[a, b, :n] = ok
        error[a, b, :n] = err
    return _Pairwise(compat, error)


def _extension_ok(T: torch.Tensor, compat: torch.Tensor, v: int, dust: int) -> torch.Tensor:
    """(P, N) bool: node j of view v is compatible with every real member of partial tuples T (P, v)."""
    P, n = T.shape[0], compat.shape[-1]
    idx = torch.where(T < 0, torch.full_like(T, dust), T)
    if n <= MAX_BITMASK_NODES:
        bits = (compat[:v, v].long() << torch.arange(n)).sum(-1)  # (v, N+1) int64 bitmasks
        acc = torch.full((P,), (1 << n) - 1, dtype=torch.long)
        for u in range(v):
            acc &= bits[u][idx[:, u]]
        return ((acc[:, None] >> torch.arange(n)) & 1).bool()
    rows = compat[torch.arange(v)[None, :], v, idx]  # (P, v, N)
    return rows.all(1)


def _added_error(T: torch.Tensor, error: torch.Tensor, v: int, n_v: int, dust: int) -> torch.Tensor:
    """(P, n_v): sum over the real members of tuples T (P, v) of their pair error with each node of view v."""
    idx = torch.where(T < 0, torch.full_like(T, dust), T)
    err_v = error[:v, v, :, :n_v]  # (v, N+1, n_v)
    out = torch.zeros(T.shape[0], n_v, dtype=error.dtype)
    for u in range(v):
        out += err_v[u][idx[:, u]]
    return out


def _grow_exact(pw: _Pairwise, nodes: _Nodes, max_edges: int) -> torch.Tensor | None:
    """Every pairwise-consistent partial tuple (P, V), or None as soon as there would be more than ``max_edges``."""
    V, dust = pw.compat.shape[0], nodes.dust
    first = torch.nonzero(nodes.valid[0, : nodes.counts[0]])[:, 0]
    T = torch.cat([torch.full((1, 1), DUSTBIN, dtype=torch.long), first[:, None]])
    for v in range(1, V):
        ok = _extension_ok(T, pw.compat, v, dust)[:, : nodes.counts[v]]
        if T.shape[0] + int(ok.sum()) > max_edges:
            return None
        p, j = torch.nonzero(ok, as_tuple=True)
        T = torch.cat([torch.cat([T, torch.full((T.shape[0], 1), DUSTBIN)], 1), torch.cat([T[p], j[:, None]], 1)])
    return T


def _grow_dominant(pw: _Pairwise, nodes: _Nodes, max_edges: int, confident: float) -> torch.Tensor:
    """Truncated growth: tuples with >= 2 real nodes take their best compatible node of each view, if its
    mean pair error with the members is <= ``confident`` (px^2), else the dustbin.

    Tuples with <= 1 real node branch exactly (dustbin and every compatible node). When the partial
    tuples exceed ``max_edges``, the ones with the lowest mean pair error are kept (<= 1 real node first).
    """
    V, dust = pw.compat.shape[0], nodes.dust
    first = torch.nonzero(nodes.valid[0, : nodes.counts[0]])[:, 0]
    T = torch.cat([torch.full((1, 1), DUSTBIN, dtype=torch.long), first[:, None]])
    err_sum = torch.zeros(T.shape[0], dtype=pw.error.dtype)
    for v in range(1, V):
        n_v = nodes.counts[v]
        if n_v == 0:
            T = torch.cat([T, torch.full((T.shape[0], 1), DUSTBIN)], 1)
            continue
        n_real = (T >= 0).sum(1)
        ok = _extension_ok(T, pw.compat, v, dust)[:, :n_v]
        added = _added_error(T, pw.error, v, n_v, dust)
        mean_added = added / n_real.clamp(min=1)[:, None]
        cand = ok & (mean_added <= confident)
        grown = (n_real >= 2) & cand.any(1)
        best = torch.where(cand, added, torch.full_like(added, float("inf"))).argmin(1)
        one = torch.nn.functional.one_hot(best, n_v).bool() & grown[:, None]
        ok = torch.where((n_real >= 2)[:, None], one, ok)
        p, j = torch.nonzero(ok, as_tuple=True)
        keep_dust = ~grown
        T = torch.cat([torch.cat([T[keep_dust], torch.full((int(keep_dust.sum()), 1), DUSTBIN)], 1),
                       torch.cat([T[p], j[:, None]], 1)])
        err_sum = torch.cat([err_sum[keep_dust], err_sum[p] + added[p, j]])
        if T.shape[0] > max_edges:
            n_real = (T >= 0).sum(1)
            pairs = (n_real * (n_real - 1) // 2).clamp(min=1)
            mean_err = torch.where(n_real <= 1, torch.full_like(err_sum, -1.0), err_sum / pairs)
            keep = torch.argsort(mean_err, stable=True)[:max_edges].sort().values
            T, err_sum = T[keep], err_sum[keep]
    return T


def grow_tuples(pw: _Pairwise, nodes: _Nodes, max_edges: int, confident: float) -> tuple[torch.Tensor, bool]:
    """Pairwise-consistent V-tuples with >= 2 real nodes, (E, V) long with DUSTBIN, and a truncation flag.

    Exact (every pairwise-consistent tuple) unless the partial tuples would exceed ``max_edges``;
    then the dominant growth of the module docstring (``truncated`` = True).
    """
    if pw.compat.shape[0] == 0:
        return torch.zeros(0, 0, dtype=torch.long), False
    dominant = _grow_dominant(pw, nodes, max_edges, confident)
    # every subset of a pairwise-consistent tuple with m real nodes is one: 2^m partial tuples at least
    largest = int((dominant >= 0).sum(1).max()) if dominant.shape[0] else 0
    T = _grow_exact(pw, nodes, max_edges) if 2 ** largest <= max_edges else None
    truncated = T is None
    T = dominant if truncated else T
    return T[(T >= 0).sum(1) >= 2], truncated


@dataclass(frozen=True)
class _FullTest:
    d_geom: torch.Tensor  # (E,) px^2, inf where nothing triangulable
    points: torch.Tensor  # (E, J, 3) mm
    m_eff: torch.Tensor  # (E,) views with positive weight (in front of the camera)


def _node_normal_equations(cams: Cameras, nodes: _Nodes) -> tuple[torch.Tensor, torch.Tensor]:
    """Each node's term of the weighted midpoint system ``sum w (I - d d^T) X = sum w (I - d d^T) C``.

    Returns (V, N+1, J, 3, 3) and (V, N+1, J, 3); the dustbin slot has weight 0, so its terms vanish.
    """
    d, w = nodes.rays, nodes.w
    eye = torch.eye(3, dtype=d.dtype)
    A = w[..., None, None] * (eye - d[..., :, None] * d[..., None, :])
    b = (A @ cams.centers()[:, None, None, :, None])[..., 0]
    return A, b


def _full_test_chunk(cams: Cameras, nodes: _Nodes, normal: tuple[torch.Tensor, torch.Tensor], edges: torch.Tensor
                     ) -> _FullTest:
    """:func:`full_test` of a chunk of edges (e, V), dense over views (dustbins have weight 0)."""
    V = cams.num_views
    idx = torch.where(edges < 0, torch.full_like(edges, nodes.dust), edges).T  # (V, e)
    views = torch.arange(V)[:, None]
    w = nodes.w[views, idx]  # (V, e, J)
    joint_ok = (w > 0).sum(0) >= 2  # (e, J)
    A = sum(normal[0][v, idx[v]] for v in range(V))  # (e, J, 3, 3)
    b = sum(normal[1][v, idx[v]] for v in range(V))
    X = torch.linalg.solve(A + MIDPOINT_TIKHONOV * torch.eye(3, dtype=A.dtype), b[..., None])[..., 0]
    X = torch.where(joint_ok[..., None], X, torch.zeros_like(X))
    proj, depth = cams.project(X)  # (V, e, J, 2), (V, e, J)
    w = torch.where((depth > MIN_DEPTH_MM) & joint_ok, w, torch.zeros_like(w))
    err = ((proj - nodes.uv[views, idx]) ** 2).sum(-1)
    num, den = (w * err).sum((0, 2)), w.sum((0, 2))
    d_geom = torch.where(den > 0, num / den.clamp(min=1e-12), torch.full_like(num, float("inf")))
    return _FullTest(d_geom, X, (w.sum(2) > 0).sum(0))


def full_test(cams: Cameras, nodes: _Nodes, edges: torch.Tensor) -> _FullTest:
    """Triangulate each edge (E, V) from all its real views and measure its reprojection error.

    Per joint seen in >= 2 of the edge's views: weighted midpoint of its rays (weights = scores);
    reprojection into those views; ``d_geom = sum w e / sum w`` over (view, joint) with ``e`` the
    squared error in px^2 and ``w`` zeroed behind the camera (``inf`` if no weight is left).
    """
    V, J = cams.num_views, nodes.uv.shape[2]
    chunk = max(1, CHUNK_ELEMENTS // (V * J))
    normal = _node_normal_equations(cams, nodes)
    parts = [_full_test_chunk(cams, nodes, normal, edges[s:s + chunk]) for s in range(0, edges.shape[0], chunk)]
    if not parts:
        return _FullTest(torch.zeros(0, dtype=cams.dtype), torch.zeros(0, J, 3, dtype=cams.dtype),
                         torch.zeros(0, dtype=torch.long))
    return _FullTest(*(torch.cat(x) for x in zip(*((p.d_geom, p.points, p.m_eff) for p in parts))))


def _singletons(counts: tuple[int, ...]) -> torch.Tensor:
    """(M, V) one edge per node, view-major, dustbin elsewhere."""
    V, M = len(counts), sum(counts)
    edges = torch.full((M, V), DUSTBIN, dtype=torch.long)
    view = torch.repeat_interleave(torch.arange(V), torch.tensor(counts, dtype=torch.long))
    local = torch.cat([torch.arange(c) for c in counts]) if M else torch.zeros(0, dtype=torch.long)
    edges[torch.arange(M), view] = local
    return edges


def build_hypergraph(cams: Cameras, node_uv: Sequence, node_score: Sequence,
                     cfg: HypergraphConfig = HypergraphConfig()) -> Hypergraph:
    """The pruned correspondence hypergraph of one frame.

    Args:
        cams: V cameras.
        node_uv: V arrays (N_v, J, 2) of node pixels (J = 1 for root candidates, 15 for poses).
        node_score: V arrays (N_v, J) of confidences; 0 = joint missing.
        cfg: thresholds.

    Returns:
        :class:`Hypergraph`: M singletons (first) plus every multi-view edge that passes
        the pairwise pre-filter and has ``d_geom <= cfg.pixel_threshold``.
    """
    nodes = _prepare_nodes(cams, node_uv, node_score)
    V = cams.num_views
    pw = pairwise_compatibility(cams, nodes, cfg.pairwise_threshold(V))
    multi, truncated = grow_tuples(pw, nodes, cfg.max_edges, cfg.dominant_scale * cfg.pixel_threshold)
    if truncated:
        warnings.warn(f"hypergraph support capped at max_edges={cfg.max_edges} partial tuples "
                      f"(V={V}, nodes={nodes.counts}); some consistent hyperedges were dropped", stacklevel=2)
    test = full_test(cams, nodes, multi)
    keep = test.d_geom <= cfg.pixel_threshold
    single = _singletons(nodes.counts)
    M, J = single.shape[0], nodes.uv.shape[2]
    edges = torch.cat([single, multi[keep]])
    num_real = (edges >= 0).sum(1)
    d_geom = torch.cat([torch.zeros(M, dtype=cams.dtype), test.d_geom[keep]])
    m_eff = torch.cat([torch.ones(M, dtype=torch.long), test.m_eff[keep]])
    cue = edge_cues(d_geom, m_eff, num_real, V, CueConfig(lam=cfg.lam, singleton_cue=cfg.singleton_cue))
    points = torch.cat([torch.zeros(M, J, 3, dtype=cams.dtype), test.points[keep]])
    node_view = torch.repeat_interleave(torch.arange(V), torch.tensor(nodes.counts, dtype=torch.long))
    flat = torch.cat([torch.arange(c) for c in nodes.counts]) if M else torch.zeros(0, dtype=torch.long)
    return Hypergraph(edges=edges, num_nodes=nodes.counts, node_uv=nodes.uv[node_view, flat],
                      node_score=nodes.w[node_view, flat], node_view=node_view, cue=cue, d_geom=d_geom,
                      points=points, num_real=num_real, truncated=truncated)

