"""Build the pruned multi-view correspondence hypergraph of one frame (or of many frames of one rig).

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
   The same mean with each pixel error in millimetres at its point's depth
   (each axis's pixels x depth / focal, :func:`_squared_errors`) must also be within the
   metric threshold unless the pixel error is within the metric floor (both times
   the pre-filter's factor; :func:`passes_tests`): a pixel threshold is ~0.8 m
   25 m away, where people are small.
2. **Growth**: partial tuples over views ``0..v-1`` are extended with the dustbin
   or with any node of view ``v`` compatible with *all* their real members, so
   only pairwise-consistent tuples ever exist (:mod:`~dispose.assignment.hypergraph_growth`).
3. **Full test** of every tuple with >= 2 real nodes: weighted midpoint of all
   its rays per joint, reprojection into its views, per-view squared errors with
   weights zeroed behind the camera, ``d_geom = sum w e / sum w`` over views and
   joints; kept if ``d_geom <= pixel_threshold`` and it passes the metric test
   (``metric_threshold``, ``metric_floor``).

Every node also gets a singleton edge (always kept); singletons come first, in
global node order, so edge ``i < M`` is the singleton of global node ``i``; the
multi-view edges follow in growth order (see the growth module).
Nodes whose scores are all zero (or not finite) take part in no multi-view edge.

The support is exponential in V by nature: a person seen in ``m`` views has
``2^m - m - 1`` consistent multi-view sub-edges (2^31 for the 31-camera dome).
A frame is grown with *dominant extension* (``Hypergraph.dominant``) when it holds a
pairwise-compatible node set larger than ``max_exact_clique`` (found greedily from the 2-view
pre-filter: someone seen by more cameras than the Stage I model was trained on, or, on crowded
rigs of more cameras, compatible nodes of several people), or when its partial tuples would
exceed ``max_edges`` (then the builder also warns and sets ``truncated``; a frame that the
``max_exact_clique`` rule already grows dominantly is only ``truncated`` when the dominant
growth itself hits ``max_edges``). Dominant extension: a partial tuple with >= 2
real nodes takes, in each later view, only its best compatible node (lowest
summed pair error) if that node's mean pair error with the members is at most
``dominant_scale * pixel_threshold``, else the dustbin; tuples with <= 1 real node branch
exactly. Each person then yields about one edge per choice of its first two
views, grown to every later view that sees it, so the support is O(M^2) for M
nodes instead of exponential; if it still exceeds ``max_edges``, the tuples with
the lowest mean pairwise error are kept (those with <= 1 real node always).

Speed: all frames given to :func:`build_hypergraphs` are processed together (nodes
flat over frames, one geometry call per stage), the pair and full tests only touch
the real members of each tuple, and the growth bookkeeping runs in numpy.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dispose.assignment import hypergraph_growth as growth
from dispose.assignment.cues import CueConfig, edge_cues
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.checks import check_shape
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate_midpoint
from dispose.geometry.cameras import MIN_DEPTH_MM
from dispose.geometry.triangulation import MIDPOINT_TIKHONOV

PAIRWISE_MODES = ("release", "scaled")
# Elements (rays x joints) processed per chunk in the pairwise and full tests.
CHUNK_ELEMENTS = 1 << 18
# Guard of the weighted-mean denominators (their positive values are sums of scores).
MIN_WEIGHT_SUM = 1e-12
# ours: the full test projects each triangulated edge into every view (no grouping by view) when
# that is at most this many times the number of (edge, member) pairs; measured ~1.7x faster at V = 5.
DENSE_PROJECTION_RATIO = 2.0


@dataclass(frozen=True)
class HypergraphConfig:
    """Pruning thresholds and caps of :func:`build_hypergraph`."""

    pixel_threshold: float = 4096.0  # release: HGDiffusion.yaml px_threshold 64 -> 64^2 px^2 (full test)
    pairwise_mode: str = "release"  # release: pairwise threshold pixel_threshold * V^2; "scaled": * pairwise_scale
    pairwise_scale: float = 4.0  # ours: scaled pre-filter = 2x the RMS of the full test
    max_edges: int = 200_000  # ours: cap on partial tuples (multi-view edges), warn + truncated when hit
    dominant_scale: float = 0.25  # ours: dominant growth only adds nodes with mean pair error <= this * pixel_threshold
    # ours: frames with a pairwise-compatible node set larger than this (greedy; someone seen by more cameras,
    # or on crowded rigs of more cameras nodes of several people) grow dominantly; 8 = the most cameras in the
    # shipped Stage I's training rigs (12 cameras: Stage I found 81 % of the people with every sub-edge, up to
    # 34000 edges per frame, 100 % with the dominant ones; docs/results.md); 0 = always exact
    max_exact_clique: int = 8
    # ours: the same tests in millimetres at the point's depth (px error x depth / fx, fy): kept only if
    # also <= this (mm^2; pairs: times the pairwise factor), so far, small people are pruned as tightly as
    # near ones (8-camera field at 19-28 m: 120 of 120 people instead of 115; Shelf, Panoptic unchanged or
    # better; docs/results.md "Crowds beyond the slots"); inf = pixels only
    metric_threshold: float = 100.0 ** 2
    # ours: ... unless the pixel error is at most this (px^2; pairs: times the pairwise factor): root noise
    # of ~2 px keeps a far camera's true matches (80 m away: tested); a tuple's residual above it, e.g.
    # whole poses with 4 px of noise 50-90 m away, is judged in mm and can be pruned (a helper's stadium:
    # compose, which therefore runs without the test; docs/results.md "Crowds beyond the slots")
    metric_floor: float = 4.0 ** 2
    lam: float = CueConfig.lam  # release: edge_cues.py
    singleton_cue: float = CueConfig.singleton_cue  # release: edge_cues.py

    def __post_init__(self) -> None:
        for name in ("pixel_threshold", "metric_threshold"):
            if not getattr(self, name) > 0:
                raise DisposeInputError(f"{name} must be positive (inf: no such test), got {getattr(self, name)!r}",
                                        field=name, fix=f"use the default {getattr(HypergraphConfig, name)!r}")
        if not self.metric_floor >= 0:
            raise DisposeInputError(f"metric_floor must be >= 0, got {self.metric_floor!r}", field="metric_floor",
                                    fix=f"use the default {HypergraphConfig.metric_floor!r}")

    def pairwise_threshold(self, num_views: int) -> float:
        """Threshold (px^2) of the 2-view pre-filter for a rig of ``num_views`` cameras."""
        return self.pixel_threshold * self.pairwise_factor(num_views)

    def pairwise_factor(self, num_views: int) -> float:
        """The 2-view pre-filter's thresholds over the full test's: ``V^2`` (release) or ``pairwise_scale``."""
        if self.pairwise_mode == "release":
            return float(num_views ** 2)
        if self.pairwise_mode == "scaled":
            return self.pairwise_scale
        raise DisposeInputError(f"unknown pairwise_mode {self.pairwise_mode!r}", field="pairwise_mode",
                                fix=f"use one of {PAIRWISE_MODES}")

    def pairwise_metric_test(self, num_views: int) -> tuple[float, float]:
        """(mm^2 threshold, px^2 floor) of the 2-view pre-filter's metric test: ``metric_threshold`` and
        ``metric_floor`` times :meth:`pairwise_factor`."""
        factor = self.pairwise_factor(num_views)
        return self.metric_threshold * factor, self.metric_floor * factor


def passes_tests(err_px: torch.Tensor | np.ndarray, err_mm: torch.Tensor | np.ndarray, threshold: float,
                 metric_threshold: float, metric_floor: float) -> torch.Tensor | np.ndarray:
    """(E,) bool: the pixel and metric tests of errors (E,) px^2 and (E,) mm^2: ``err_px <= threshold`` and
    (``err_mm <= metric_threshold`` or ``err_px <= metric_floor``)."""
    return (err_px <= threshold) & ((err_mm <= metric_threshold) | (err_px <= metric_floor))


@dataclass(frozen=True)
class _Nodes:
    """Nodes of B frames, flat (G nodes: frame-major, then view-major, then detection order)."""

    uv: torch.Tensor  # (G, J, 2) px, 0 where missing
    w: torch.Tensor  # (G, J) scores, 0 where missing
    rays: torch.Tensor  # (G, J, 3) unit world directions
    layout: growth.NodeLayout


def _frame_arrays(cams: Cameras, node_uv: Sequence, node_score: Sequence, dims: dict, where: str
                  ) -> tuple[list, list]:
    """One frame's V (N_v, J, 2) and (N_v, J) tensors, shape-checked (J shared through ``dims``)."""
    V = cams.num_views
    if len(node_uv) != V or len(node_score) != V:
        raise DisposeInputError(f"got {len(node_uv)} {where}node_uv and {len(node_score)} node_score lists for "
                                f"{V} cameras", field=f"{where}node_uv",
                                fix="pass one (N_v, J, 2) array and one (N_v, J) array per camera")
    uvs, ss = [], []
    for v in range(V):
        uv = torch.as_tensor(node_uv[v], dtype=cams.dtype)
        s = torch.as_tensor(node_score[v], dtype=cams.dtype)
        J = dims.get("J", uv.shape[1] if uv.dim() == 3 else -1)
        if uv.dim() != 3 or tuple(uv.shape[1:]) != (J, 2) or tuple(s.shape) != (uv.shape[0], J):
            shared = {"J": dims["J"]} if "J" in dims else {}  # slow path: let check_shape word the error
            check_shape(uv, "N J 2", shared, f"{where}node_uv[{v}]")
            check_shape(s, f"{uv.shape[0]} J", shared, f"{where}node_score[{v}]")
        dims["J"] = J
        uvs.append(uv)
        ss.append(s)
    return uvs, ss


def _prepare_nodes(cams: Cameras, frames_uv: Sequence, frames_score: Sequence, batched: bool = True) -> _Nodes:
    """Flat nodes of B frames (``frames_uv[b][v]`` (N, J, 2) px, ``frames_score[b][v]`` (N, J))."""
    V = cams.num_views
    if len(frames_uv) != len(frames_score):
        raise DisposeInputError(f"got {len(frames_uv)} frames of node_uv and {len(frames_score)} of node_score",
                                field="node_uv", fix="pass one node_uv and one node_score list per frame")
    dims: dict[str, int] = {}
    uvs, ss = [], []
    for b, (fu, fs) in enumerate(zip(frames_uv, frames_score)):
        u, s = _frame_arrays(cams, fu, fs, dims, f"frame {b} " if batched else "")
        uvs += u
        ss += s
    J = dims.get("J", 1)
    counts = np.array([int(u.shape[0]) for u in uvs], dtype=np.int64).reshape(len(frames_uv), V)
    uv = torch.cat(uvs) if uvs else torch.zeros(0, J, 2, dtype=cams.dtype)
    s = torch.cat(ss) if ss else torch.zeros(0, J, dtype=cams.dtype)
    ok = torch.isfinite(uv).all(-1) & torch.isfinite(s)
    uv = torch.where(ok[..., None], uv, torch.zeros_like(uv))
    w = torch.where(ok, s.clamp(min=0), torch.zeros_like(s))
    layout = growth.NodeLayout.from_counts(counts, (w.sum(-1) > 0).numpy())
    view_t, slot_t, width = _view_slots(layout.view, V)
    pad = torch.zeros(V, width, J, 2, dtype=cams.dtype)
    pad[view_t, slot_t] = uv
    rays = cams.pixels_to_rays(pad)[view_t, slot_t]
    return _Nodes(uv=uv, w=w, rays=rays, layout=layout)


def _view_slots(views: np.ndarray, num_views: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Views (P,), each entry's rank among the entries of its view (P,), and the largest rank + 1 (>= 1)."""
    per_view = np.bincount(views, minlength=num_views)
    by_view = np.argsort(views, kind="stable")
    slot = np.empty_like(by_view)
    slot[by_view] = np.arange(views.size) - (np.cumsum(per_view) - per_view)[views[by_view]]
    return torch.from_numpy(views), torch.from_numpy(slot), max(int(per_view.max(initial=0)), 1)


def _project_by_view(cams: Cameras, X: torch.Tensor, views: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Project points X (P, J, 3) mm, entry p into camera ``views[p]``: uv (P, J, 2) px, depth (P, J) mm.

    Entries are grouped per view (padded to (V, L, J, 3)) so each camera's parameters broadcast.
    """
    view_t, slot_t, width = _view_slots(views, cams.num_views)
    pad = torch.zeros(cams.num_views, width, *X.shape[1:], dtype=X.dtype)
    pad[view_t, slot_t] = X
    uv, depth = cams.project_per_view(pad)
    return uv[view_t, slot_t], depth[view_t, slot_t]


def _node_pairs(layout: growth.NodeLayout) -> tuple[np.ndarray, np.ndarray]:
    """All pairs (a, b) of nodes of one frame with ``view(a) < view(b)``, a-major."""
    per_frame = layout.counts.sum(1)
    end = np.repeat(np.cumsum(per_frame), per_frame)  # (G,) one past the last node of each node's frame
    later = end - np.arange(layout.num_nodes) - 1
    a = np.repeat(np.arange(layout.num_nodes), later)
    b = a + 1 + np.arange(a.size) - np.repeat(np.cumsum(later) - later, later)
    keep = layout.view[a] != layout.view[b]
    return a[keep], b[keep]


def _squared_errors(cams: Cameras, proj: torch.Tensor, uv: torch.Tensor, depth: torch.Tensor, views: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Squared reprojection errors (P, J) px^2 of ``proj`` against ``uv`` (P, J, 2) px, and the same in mm^2 at
    ``depth`` (P, J) mm in cameras ``views`` (P,): each axis's pixels times depth / its focal length (fx, fy);
    depths behind the camera count as ``MIN_DEPTH_MM``."""
    d = proj - uv
    focal = torch.stack([cams.K[:, 0, 0], cams.K[:, 1, 1]], -1)[views][:, None, :]  # (P, 1, 2) px
    mm = d * depth.clamp(min=MIN_DEPTH_MM)[..., None] / focal
    return (d ** 2).sum(-1), (mm ** 2).sum(-1)


def _pair_errors(cams: Cameras, nodes: _Nodes, a_np: np.ndarray, b_np: np.ndarray
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Score-weighted mean squared 2-view errors of node pairs ``(a, b)`` (Q,): (Q,) px^2 and (Q,) mm^2.

    The mm^2 error measures each pixel error at the point's depth in that view (:func:`_squared_errors`);
    both are 0 where the two nodes share no confident joint (cannot be refuted).
    """
    a, b = torch.from_numpy(a_np), torch.from_numpy(b_np)
    view = torch.from_numpy(nodes.layout.view)
    va, vb = view[a], view[b]
    Q, J = a.numel(), nodes.uv.shape[1]
    wa, wb = nodes.w[a], nodes.w[b]
    both = (wa > 0) & (wb > 0)
    wa, wb = wa * both, wb * both
    C = cams.centers()
    origins = torch.stack([C[va], C[vb]])[:, :, None, :].expand(2, Q, J, 3).reshape(2, -1, 3)
    X = triangulate_midpoint(origins, torch.stack([nodes.rays[a], nodes.rays[b]]).reshape(2, -1, 3),
                          torch.stack([wa, wb]).reshape(2, -1) + (~both).reshape(1, -1)).reshape(Q, J, 3)
    views_ab = torch.cat([va, vb])
    proj, depth = _project_by_view(cams, torch.cat([X, X]), views_ab.numpy())
    err, err_mm = _squared_errors(cams, proj, nodes.uv[torch.cat([a, b])], depth, views_ab)
    den = (wa + wb).sum(-1)

    def mean(e: torch.Tensor) -> torch.Tensor:
        num = (wa * e[:Q] + wb * e[Q:]).sum(-1)
        return torch.where(den > 0, num / den.clamp(min=MIN_WEIGHT_SUM), torch.zeros_like(num))
    return mean(err), mean(err_mm)


@dataclass(frozen=True)
class _Pairwise:
    """Pairwise pre-filter of node pairs ``(a, b)`` (Q,) of one frame, ``view(a) < view(b)``."""

    a: np.ndarray
    b: np.ndarray
    error: np.ndarray  # (Q,) px^2
    compat: np.ndarray  # (Q,) bool: both errors within their thresholds and both nodes valid


def pairwise_compatibility(cams: Cameras, nodes: _Nodes, threshold: float,
                           metric_test: tuple[float, float] = (math.inf, 0.0)) -> _Pairwise:
    """2-view midpoint test of every node pair of every view pair ``u < v`` (see the module docstring).

    ``threshold`` px^2 and ``metric_test`` (mm^2 threshold, px^2 floor) judge the pair's two errors
    (:func:`_pair_errors`, :func:`passes_tests`).
    """
    a, b = _node_pairs(nodes.layout)
    J = nodes.uv.shape[1]
    per_chunk = max(1, CHUNK_ELEMENTS // J)
    parts = [_pair_errors(cams, nodes, a[s:s + per_chunk], b[s:s + per_chunk]) for s in range(0, a.size, per_chunk)]
    empty = np.zeros(0, dtype=torch.empty(0, dtype=cams.dtype).numpy().dtype)
    err, err_mm = (torch.cat(x).numpy() for x in zip(*parts)) if parts else (empty, empty)
    valid = nodes.layout.valid
    return _Pairwise(a=a, b=b, error=err,
                     compat=passes_tests(err, err_mm, threshold, *metric_test) & valid[a] & valid[b])


@dataclass(frozen=True)
class _FullTest:
    d_geom: torch.Tensor  # (E,) px^2, inf where nothing triangulable
    d_metric: torch.Tensor  # (E,) mm^2 (the same mean, each error at its point's depth), inf likewise
    points: torch.Tensor  # (E, J, 3) mm
    m_eff: torch.Tensor  # (E,) views with positive weight (in front of the camera)


def _node_normal_equations(cams: Cameras, nodes: _Nodes) -> tuple[torch.Tensor, torch.Tensor]:
    """Each node's term of the weighted midpoint system ``sum w (I - d d^T) X = sum w (I - d d^T) C``.

    Returns (G, J, 3, 3) and (G, J, 3).
    """
    d, w = nodes.rays, nodes.w
    eye = torch.eye(3, dtype=d.dtype)
    A = w[..., None, None] * (eye - d[..., :, None] * d[..., None, :])
    C = cams.centers()[torch.from_numpy(nodes.layout.view)]
    b = (A @ C[:, None, :, None])[..., 0]
    return A, b


def _full_test_chunk(cams: Cameras, nodes: _Nodes, normal: tuple[torch.Tensor, torch.Tensor], edges: np.ndarray
                     ) -> _FullTest:
    """:func:`full_test` of a chunk of edges (e, V) of global ids, over their real members only."""
    e, J = edges.shape[0], nodes.uv.shape[1]
    rows_np, views_np = np.nonzero(edges >= 0)  # members, edge-major in view order
    rows, g = torch.from_numpy(rows_np), torch.from_numpy(edges[rows_np, views_np])
    w = nodes.w[g]  # (nnz, J)
    joint_ok = torch.zeros(e, J, dtype=torch.long).index_add_(0, rows, (w > 0).long()) >= 2
    A = torch.zeros(e, J, 3, 3, dtype=w.dtype).index_add_(0, rows, normal[0][g])
    b = torch.zeros(e, J, 3, dtype=w.dtype).index_add_(0, rows, normal[1][g])
    X = torch.linalg.solve(A + MIDPOINT_TIKHONOV * torch.eye(3, dtype=A.dtype), b[..., None])[..., 0]
    X = torch.where(joint_ok[..., None], X, torch.zeros_like(X))
    views = torch.from_numpy(views_np)
    if cams.num_views * e <= DENSE_PROJECTION_RATIO * rows_np.size:
        proj, depth = (x[views, rows] for x in cams.project(X))
    else:
        proj, depth = _project_by_view(cams, X[rows], views_np)
    w = torch.where((depth > MIN_DEPTH_MM) & joint_ok[rows], w, torch.zeros_like(w))
    err, err_mm = _squared_errors(cams, proj, nodes.uv[g], depth, views)
    den = torch.zeros(e, dtype=w.dtype).index_add_(0, rows, w.sum(-1))

    def mean(per_member: torch.Tensor) -> torch.Tensor:
        num = torch.zeros(e, dtype=w.dtype).index_add_(0, rows, (w * per_member).sum(-1))
        return torch.where(den > 0, num / den.clamp(min=MIN_WEIGHT_SUM), torch.full_like(num, float("inf")))
    m_eff = torch.zeros(e, dtype=torch.long).index_add_(0, rows, (w.sum(-1) > 0).long())
    return _FullTest(mean(err), mean(err_mm), X, m_eff)


def full_test(cams: Cameras, nodes: _Nodes, edges: np.ndarray) -> _FullTest:
    """Triangulate each edge (E, V) of global node ids from all its real views and measure its reprojection error.

    Per joint seen in >= 2 of the edge's views: weighted midpoint of its rays (weights = scores);
    reprojection into those views; ``d_geom = sum w e / sum w`` over (view, joint) with ``e`` the
    squared error in px^2 and ``w`` zeroed behind the camera (``inf`` if no weight is left).
    """
    V, J = cams.num_views, nodes.uv.shape[1]
    chunk = max(1, CHUNK_ELEMENTS // (V * J))
    normal = _node_normal_equations(cams, nodes)
    parts = [_full_test_chunk(cams, nodes, normal, edges[s:s + chunk]) for s in range(0, edges.shape[0], chunk)]
    if not parts:
        return _FullTest(torch.zeros(0, dtype=cams.dtype), torch.zeros(0, dtype=cams.dtype),
                         torch.zeros(0, J, 3, dtype=cams.dtype), torch.zeros(0, dtype=torch.long))
    return _FullTest(*(torch.cat(x) for x in zip(*((p.d_geom, p.d_metric, p.points, p.m_eff) for p in parts))))


def _assemble(cams: Cameras, nodes: _Nodes, T: np.ndarray, tf: np.ndarray, test: _FullTest, truncated: np.ndarray,
              dominant: np.ndarray, cfg: HypergraphConfig) -> list[Hypergraph]:
    """Per frame: its singletons, then its tuples that pass the full test (local ids)."""
    lay = nodes.layout
    (B, V), G, J = lay.counts.shape, lay.num_nodes, nodes.uv.shape[1]
    keep = passes_tests(test.d_geom, test.d_metric, cfg.pixel_threshold, cfg.metric_threshold,
                        cfg.metric_floor).numpy()
    multi, mf = T[keep], tf[keep]
    multi = np.where(multi >= 0, multi - lay.offsets[mf], DUSTBIN)
    single = np.full((G, V), DUSTBIN, dtype=np.int64)
    single[np.arange(G), lay.view] = lay.local
    frame = np.concatenate([lay.frame, mf])
    order = torch.from_numpy(np.argsort(frame, kind="stable"))
    edges = torch.from_numpy(np.concatenate([single, multi]))[order]
    num_real = (edges >= 0).sum(1)
    keep_t = torch.from_numpy(keep)
    d_geom = torch.cat([torch.zeros(G, dtype=cams.dtype), test.d_geom[keep_t]])[order]
    m_eff = torch.cat([torch.ones(G, dtype=torch.long), test.m_eff[keep_t]])[order]
    points = torch.cat([torch.zeros(G, J, 3, dtype=cams.dtype), test.points[keep_t]])[order]
    cue = edge_cues(d_geom, m_eff, num_real, V, CueConfig(lam=cfg.lam, singleton_cue=cfg.singleton_cue))
    sizes = np.bincount(frame, minlength=B).tolist()
    per_edge = [x.split(sizes) for x in (edges, cue, d_geom, points, num_real)]
    node_sizes = lay.counts.sum(1).tolist()
    view = torch.from_numpy(lay.view)
    per_node = [x.split(node_sizes) for x in (nodes.uv, nodes.w, view)]
    return [Hypergraph(edges=per_edge[0][f], num_nodes=tuple(lay.counts[f].tolist()), node_uv=per_node[0][f],
                       node_score=per_node[1][f], node_view=per_node[2][f], cue=per_edge[1][f], d_geom=per_edge[2][f],
                       points=per_edge[3][f], num_real=per_edge[4][f], truncated=bool(truncated[f]),
                       dominant=bool(dominant[f]))
            for f in range(B)]


def _build(cams: Cameras, frames_uv: Sequence, frames_score: Sequence, cfg: HypergraphConfig, batched: bool
           ) -> list[Hypergraph]:
    nodes = _prepare_nodes(cams, frames_uv, frames_score, batched)
    V = cams.num_views
    pw = pairwise_compatibility(cams, nodes, cfg.pairwise_threshold(V), cfg.pairwise_metric_test(V))
    T, tf, truncated, dominant = growth.grow_tuples(nodes.layout, pw.a, pw.b, pw.error, pw.compat, cfg.max_edges,
                                                    cfg.dominant_scale * cfg.pixel_threshold, cfg.max_exact_clique)
    if truncated.any():
        where = f"frames {np.nonzero(truncated)[0].tolist()}, " if batched else ""
        # no per-frame numbers in the text of a single frame: the command line shows a text once, not per frame
        counts = f", nodes={tuple(nodes.layout.counts[int(np.argmax(truncated))].tolist())}" if batched else ""
        warnings.warn(f"hypergraph support capped at max_edges={cfg.max_edges} partial tuples "
                      f"({where}V={V}{counts}); some consistent hyperedges were dropped, so people may be "
                      "missed or mixed up in these frames (a synthetic 8-camera field of 12 players reached the cap "
                      "before the hypergraph's metric test, and dispose found 115 of 120, mvpose 120; "
                      "docs/results.md, \"Crowds beyond the slots\"): for such crowded frames "
                      "--method mvpose (or mvpose+stage2) is the safer choice", stacklevel=3)
    test = full_test(cams, nodes, T)
    return _assemble(cams, nodes, T, tf, test, truncated, dominant, cfg)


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
    return _build(cams, [node_uv], [node_score], cfg, batched=False)[0]


def build_hypergraphs(cams: Cameras, node_uv: Sequence[Sequence], node_score: Sequence[Sequence],
                      cfg: HypergraphConfig = HypergraphConfig()) -> list[Hypergraph]:
    """:func:`build_hypergraph` of B frames of one rig at once (same result per frame, much less overhead).

    Args:
        cams: V cameras shared by all frames.
        node_uv: B lists of V arrays (N_bv, J, 2) px (one J for the whole batch).
        node_score: B lists of V arrays (N_bv, J).
        cfg: thresholds.

    Returns:
        B :class:`Hypergraph`, each equal to ``build_hypergraph(cams, node_uv[b], node_score[b], cfg)``;
        one warning lists the frames whose support was capped.
    """
    return _build(cams, node_uv, node_score, cfg, batched=True)
