"""Greedy rounding of the soft assignment, root triangulation and root confidence (release decode.py).

1. Edge score = max(x0_hat, 0) * max(z_e, 0) (x0_hat <= 1/N in capacity mode).
2. Drop scores <= the threshold (``matcher_threshold``; ours: at most ``relative_threshold`` x the
   frame's best score, :func:`score_threshold`) and edges with fewer than ``min_real_views``
   real views; sort descending (stable: ties keep the lower edge index first).
3. Accept an edge when none of its nodes is used yet, up to ``max_people``; mark its
   nodes used (this is the paper's "suppress collinear entries").
3b. (ours, ``merge_complementary``) Merge accepted edges with no view in common whose union is
   a retained hyperedge: one person split in two (:func:`merge_complementary`).
4. Triangulate the accepted edges' root pixels with the weighted DLT of
   :func:`dispose.geometry.triangulate` (weights = node scores; the release uses a
   ray-space DLT with the same weights).
5. Confidence = sqrt(edge score * c): with a heatmap sampler (release), c is the mean
   over ALL V views of the root heatmap at the root's projection (0 behind the camera
   or outside the image); without one, c is the mean node score over the edge's real
   views.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.checks import Range, check_integer, check_real
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate

# heatmap_sampler(uv (V, P, 2) px) -> (V, P) root heatmap values in [0, 1]
HeatmapSampler = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class DecodeConfig:
    """Greedy rounding settings (release: src/models/assignment/decode.py)."""

    matcher_threshold: float = 1e-3  # release: matcher_threshold
    min_real_views: int = 2  # release: edges with < 2 real views are dropped
    max_people: int = 10  # release: N = 10 slots
    # ours (not in paper or release): accepted edges with no view in common whose union is itself a
    # retained hyperedge (so it passed the geometric pruning) are one person split in two; merge them
    merge_complementary: bool = True
    # ours: with > 0, the score threshold is min(matcher_threshold, relative_threshold * the frame's best
    # score), so that frames whose support is large (many cameras: each node's mass spreads over
    # thousands of sub-tuples) still decode; 0 = the release's absolute threshold only. With capacity
    # marginals (scores <= 1/N = 0.1) this is never above matcher_threshold, so it alone decides by default
    relative_threshold: float = 0.01

    def __post_init__(self) -> None:
        for name in ("matcher_threshold", "relative_threshold"):
            check_real(getattr(self, name), name, Range(0.0), f"use the default {getattr(DecodeConfig, name)}")
        for name in ("min_real_views", "max_people"):
            check_integer(getattr(self, name), name, 1, None, f"use the release's {getattr(DecodeConfig, name)}")


@dataclass(frozen=True)
class RootDecoding:
    """Decoded persons of one frame.

    Attributes:
        edges: (P, V) long, node index within each view or DUSTBIN.
        roots: (P, 3) world mm (zeros where not triangulable).
        scores: (P,) confidence in [0, 1].
        edge_index: (P,) long, row of each person's hyperedge in the frame's support.
    """

    edges: torch.Tensor
    roots: torch.Tensor
    scores: torch.Tensor
    edge_index: torch.Tensor


def edge_scores(x0_hat: torch.Tensor, cue: torch.Tensor) -> torch.Tensor:
    """(E,) score = max(x0_hat, 0) * max(cue, 0)."""
    return x0_hat.clamp(min=0) * cue.to(x0_hat.dtype).clamp(min=0)


def score_threshold(score: torch.Tensor, cfg: DecodeConfig = DecodeConfig()) -> float:
    """The frame's edge-score threshold: ``min(matcher_threshold, relative_threshold * max score)``
    (just ``matcher_threshold``, the release's, when ``relative_threshold`` is 0). ``score``: (E,)."""
    if cfg.relative_threshold > 0 and score.numel():
        return min(cfg.matcher_threshold, cfg.relative_threshold * float(score.max()))
    return cfg.matcher_threshold


def greedy_round(x0_hat: torch.Tensor, cue: torch.Tensor, edges: torch.Tensor, num_real: torch.Tensor,
                 cfg: DecodeConfig = DecodeConfig()) -> torch.Tensor:
    """Disjoint hyperedges of one frame, greedily by descending score.

    Args:
        x0_hat: (E,) sampled masses. cue: (E,) geometric cue z_e in [0, 1].
        edges: (E, V) node index per view or DUSTBIN. num_real: (E,) real views per edge.

    Returns:
        (P,) long indices into ``edges``, in acceptance order (descending score).
    """
    _check_edge_table(edges, "edges")
    score = _checked_scores(x0_hat, cue, edges, num_real)
    if num_real.dtype.is_floating_point or num_real.dtype == torch.bool or \
            not torch.equal(num_real.cpu().long(), (edges.cpu() != DUSTBIN).sum(1)):
        raise DisposeInputError("num_real disagrees with edges (its real, non-dustbin entries per row)",
                                field="num_real", fix="pass (edges != -1).sum(1)")
    return _greedy_on_scores(score, edges, num_real, cfg)


def _checked_scores(x0_hat: torch.Tensor, cue: torch.Tensor, edges: torch.Tensor, num_real: torch.Tensor
                    ) -> torch.Tensor:
    """(E,) float64 CPU edge scores, after checking that every input has one value per hyperedge and that
    the masses and cues are finite (NaN would silently count as 0)."""
    E = edges.shape[0]
    for name, x in (("x0_hat", x0_hat), ("cue", cue), ("num_real", num_real)):
        if x.shape != (E,):
            raise DisposeInputError(f"{name} must have shape ({E},), got {tuple(x.shape)}", field=name,
                                    fix="one value per hyperedge")
    for name, x in (("x0_hat", x0_hat), ("cue", cue)):
        _check_finite(x, name)
    return edge_scores(x0_hat.detach().double(), cue.detach()).cpu()


def _check_finite(x: torch.Tensor, name: str) -> None:
    """One vectorised test: refuse NaN or +-inf in ``x``, naming the argument."""
    if not bool(torch.isfinite(x).all()):
        raise DisposeInputError(f"{name} contains NaN or inf", field=name, fix="pass finite values")


def _check_edge_table(edges: object, name: str, num_nodes: int | None = None) -> None:
    """Refuse an edge table that is not a 2-D integer tensor with entries in [-1, num_nodes) (DUSTBIN = -1;
    ``num_nodes`` None: no upper bound). An entry of -2 would silently index from the end."""
    hint = "node ids" if num_nodes is None else f"node ids in 0..{num_nodes - 1}"
    if not isinstance(edges, torch.Tensor) or edges.dim() != 2 or edges.is_floating_point() or edges.is_complex() \
            or edges.dtype == torch.bool:
        got = f"{edges.dtype} tensor of shape {tuple(edges.shape)}" if isinstance(edges, torch.Tensor) \
            else type(edges).__name__
        raise DisposeInputError(f"{name} must be a (P, V) integer tensor, got {got}", field=name,
                                fix=f"pass {hint} per view, -1 for the dustbin")
    if edges.numel():
        low, high = int(edges.min()), int(edges.max())
        if low < DUSTBIN or (num_nodes is not None and high >= num_nodes):
            raise DisposeInputError(f"{name} holds node id {low if low < DUSTBIN else high}"
                                    + ("" if num_nodes is None else f" but there are {num_nodes} nodes"),
                                    field=name, fix=f"use {hint}, -1 for the dustbin")


def _greedy_on_scores(score: torch.Tensor, edges: torch.Tensor, num_real: torch.Tensor, cfg: DecodeConfig
                      ) -> torch.Tensor:
    """:func:`greedy_round` on precomputed (E,) CPU scores."""
    E = edges.shape[0]
    ok = (score > score_threshold(score, cfg)) & (num_real.cpu() >= cfg.min_real_views)
    cand = torch.nonzero(ok).flatten()
    cand = cand[torch.argsort(score[cand], descending=True, stable=True)].numpy()
    rows = edges.detach().cpu().numpy()
    if E == 0 or cand.size == 0:
        return torch.zeros(0, dtype=torch.long, device=edges.device)
    used = np.zeros((rows.shape[1], int(rows.max()) + 2), dtype=bool)  # column -1 = dustbin, never set
    views = np.arange(rows.shape[1])
    chosen = []
    for e in cand:
        if len(chosen) >= cfg.max_people:
            break
        real = rows[e] != DUSTBIN
        if used[views[real], rows[e][real]].any():
            continue
        used[views[real], rows[e][real]] = True
        chosen.append(int(e))
    return torch.tensor(chosen, dtype=torch.long, device=edges.device)


def merge_complementary(chosen: torch.Tensor, edges: torch.Tensor, score: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge accepted edges that are parts of one retained hyperedge.

    Greedy rounding can accept two edges with no view in common, e.g. ``(a, b, -, -)`` and
    ``(-, -, c, d)``, when the support also holds their union ``(a, b, c, d)``: one person whose
    mass the projection spread over sub-edges, who would otherwise be output twice. Pairs are merged
    while one exists (highest combined score first); the union takes the sum of the parts' scores.

    Args:
        chosen: (P,) accepted edge indices (``greedy_round``). edges: (E, V) node index or DUSTBIN.
        score: (E,) edge scores (``edge_scores``).

    Returns:
        (P',) edge indices (P' <= P) and their (P',) scores, in descending score order.
    """
    _check_edge_table(edges, "edges")
    E = edges.shape[0]
    if score.shape != (E,):
        raise DisposeInputError(f"score must have shape ({E},), got {tuple(score.shape)}", field="score",
                                fix="one score per hyperedge")
    _check_finite(score, "score")
    if not isinstance(chosen, torch.Tensor) or chosen.dim() != 1 or chosen.is_floating_point() or \
            chosen.is_complex() or chosen.dtype == torch.bool or \
            (chosen.numel() and not 0 <= int(chosen.min()) <= int(chosen.max()) < E):
        raise DisposeInputError(f"chosen must be a (P,) integer tensor of edge indices in 0..{E - 1}", field="chosen",
                                fix="pass greedy_round's output")
    return _merge_complementary(chosen, edges, score)


def _merge_complementary(chosen: torch.Tensor, edges: torch.Tensor, score: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`merge_complementary` on checked inputs."""
    rows = edges.detach().cpu().numpy()
    people = [(int(e), float(score[e])) for e in chosen.tolist()]
    real = rows[chosen.cpu().numpy()] != DUSTBIN  # (P, V)
    if not (~(real[:, None] & real[None]).any(-1) & ~np.eye(len(real), dtype=bool)).any():
        return chosen, torch.tensor([p[1] for p in people], dtype=score.dtype)  # no complementary pair
    index = {tuple(r): e for e, r in enumerate(rows.tolist())}
    while True:
        best = None
        for i in range(len(people)):
            for j in range(i + 1, len(people)):
                a, b = rows[people[i][0]], rows[people[j][0]]
                if ((a != DUSTBIN) & (b != DUSTBIN)).any():
                    continue
                union = index.get(tuple(np.where(a != DUSTBIN, a, b).tolist()))
                total = people[i][1] + people[j][1]
                if union is not None and (best is None or total > best[2]):
                    best = (i, j, total, union)
        if best is None:
            break
        i, j, total, union = best
        people = [p for k, p in enumerate(people) if k not in (i, j)] + [(union, total)]
    people.sort(key=lambda p: -p[1])
    return (torch.tensor([p[0] for p in people], dtype=torch.long, device=edges.device),
            torch.tensor([p[1] for p in people], dtype=score.dtype))


def triangulate_roots(cams: Cameras, node_uv: torch.Tensor, node_score: torch.Tensor,
                      edges_global: torch.Tensor) -> torch.Tensor:
    """Weighted DLT of the selected edges' root pixels.

    Args:
        cams: V cameras.
        node_uv: (M, 2) root pixels of every node (global ids, view-major), or (M, 1, 2).
        node_score: (M,) node confidences (the DLT weights), or (M, 1).
        edges_global: (P, V) global node ids or DUSTBIN (``Hypergraph.global_edges()`` rows).

    Returns:
        (P, 3) world mm; rows with fewer than two positively weighted views are zeros.
    """
    _check_edge_table(edges_global, "edges_global", node_score.numel())
    return _triangulate_roots(cams, node_uv, node_score, edges_global)


def _triangulate_roots(cams: Cameras, node_uv: torch.Tensor, node_score: torch.Tensor,
                       edges_global: torch.Tensor) -> torch.Tensor:
    """:func:`triangulate_roots` on a checked edge table."""
    uv, w = _gather_nodes(node_uv, node_score, edges_global)
    if edges_global.shape[1] != cams.num_views:
        raise DisposeInputError(f"edges have {edges_global.shape[1]} views, cameras {cams.num_views}",
                                field="edges_global", fix="use the cameras of the hypergraph's frame")
    return triangulate(cams, uv.transpose(0, 1), w.T).points


def root_confidence(edge_score: torch.Tensor, roots: torch.Tensor, node_score: torch.Tensor,
                    edges_global: torch.Tensor, cams: Cameras | None = None,
                    heatmap_sampler: HeatmapSampler | None = None) -> torch.Tensor:
    """(P,) sqrt(edge score * c) with c from the heatmaps (release) or the node scores (see module doc).

    ``edge_score`` (P,), ``roots`` (P, 3), ``node_score`` (M,), ``edges_global`` (P, V) global node ids or
    DUSTBIN; the scores of the edges' nodes and, with a heatmap sampler, the roots must be finite."""
    _check_edge_table(edges_global, "edges_global", node_score.numel())
    P = edges_global.shape[0]
    if edge_score.shape != (P,):
        raise DisposeInputError(f"edge_score must have shape ({P},), got {tuple(edge_score.shape)}",
                                field="edge_score", fix="one score per edge of edges_global")
    _check_finite(edge_score, "edge_score")
    _check_finite(_node_weights(node_score, edges_global), "node_score")
    if heatmap_sampler is not None:
        _check_finite(roots, "roots")
    return _root_confidence(edge_score, roots, node_score, edges_global, cams, heatmap_sampler)


def _root_confidence(edge_score: torch.Tensor, roots: torch.Tensor, node_score: torch.Tensor,
                     edges_global: torch.Tensor, cams: Cameras | None = None,
                     heatmap_sampler: HeatmapSampler | None = None) -> torch.Tensor:
    """:func:`root_confidence` on checked inputs."""
    if heatmap_sampler is not None:
        if cams is None:
            raise DisposeInputError("a heatmap sampler needs the cameras", field="cams", fix="pass cams")
        uv, depth = cams.project(roots.to(cams.dtype))  # (V, P, 2), (V, P)
        values = heatmap_sampler(uv).to(edge_score.dtype)
        seen = (depth > 0) & cams.inside_image(uv)
        c = torch.where(seen, values, torch.zeros_like(values)).mean(0)
    else:
        w = _node_weights(node_score, edges_global)
        real = (edges_global != DUSTBIN).to(w.dtype)
        c = (w * real).sum(1) / real.sum(1).clamp(min=1)
    return (edge_score.clamp(min=0) * c.to(edge_score.dtype).clamp(min=0)).sqrt()


def decode_roots(graph: Hypergraph, x0_hat: torch.Tensor, cams: Cameras, cfg: DecodeConfig = DecodeConfig(),
                 heatmap_sampler: HeatmapSampler | None = None, root_joint: int = 0) -> RootDecoding:
    """Greedy rounding + triangulation + confidence for one frame.

    Args:
        graph: the frame's hypergraph (E edges). x0_hat: (E,) sampled masses.
        cams: the frame's V cameras.
        root_joint: index into the J axis of ``graph.node_uv`` (0 for root-only graphs).
    """
    escore = _checked_scores(x0_hat, graph.cue, graph.edges, graph.num_real)
    sel = _greedy_on_scores(escore, graph.edges, graph.num_real, cfg)
    # the graph's tables are valid by construction (build_hypergraph), the scores were checked above
    if cfg.merge_complementary:
        sel, sel_score = _merge_complementary(sel, graph.edges, escore)
    else:
        sel_score = escore[sel.cpu()]
    g_edges = graph.global_edges()[sel]
    uv, score = graph.node_uv[:, root_joint], graph.node_score[:, root_joint]
    roots = _triangulate_roots(cams, uv, score, g_edges)
    conf = _root_confidence(sel_score.to(device=roots.device, dtype=roots.dtype), roots, score, g_edges, cams,
                            heatmap_sampler)
    return RootDecoding(edges=graph.edges[sel], roots=roots, scores=conf, edge_index=sel)


def make_heatmap_sampler(heatmaps: torch.Tensor, image_size: torch.Tensor) -> HeatmapSampler:
    """Bilinear sampler of root heatmaps (V, h, w) that cover each full image (V, 2) (W, H) px.

    Pixel u maps to heatmap column (u + 0.5) * w / W - 0.5 (pixel centres aligned);
    outside the heatmap the value is 0.
    """
    V = heatmaps.shape[0]
    size = image_size.to(heatmaps.dtype).reshape(V, 1, 2)

    def sample(uv: torch.Tensor) -> torch.Tensor:
        grid = (uv.to(heatmaps.dtype) + 0.5) / size * 2 - 1  # (V, P, 2) in [-1, 1]
        out = torch.nn.functional.grid_sample(heatmaps[:, None], grid[:, None], mode="bilinear",
                                              padding_mode="zeros", align_corners=False)
        return out[:, 0, 0]  # (V, P)

    return sample


def _node_weights(node_score: torch.Tensor, edges_global: torch.Tensor) -> torch.Tensor:
    """(P, V) scores of the edges' nodes (:func:`_gather_nodes` without pixels); dustbin entries get 0."""
    return _gather_nodes(node_score.new_zeros((node_score.numel(), 2)), node_score, edges_global)[1]


def _gather_nodes(node_uv: torch.Tensor, node_score: torch.Tensor,
                  edges_global: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(P, V, 2) pixels and (P, V) weights of the edges' nodes; dustbin entries get weight 0."""
    uv = node_uv.reshape(node_uv.shape[0], 2) if node_uv.dim() == 3 else node_uv
    score = node_score.reshape(-1)
    if uv.shape != (score.shape[0], 2):
        raise DisposeInputError(f"node_uv must be (M, 2) with M = {score.shape[0]}, got {tuple(node_uv.shape)}",
                                field="node_uv", fix="one root pixel per node")
    real = edges_global != DUSTBIN
    idx = torch.where(real, edges_global, torch.zeros_like(edges_global)).long()
    if score.numel() == 0:
        P, V = edges_global.shape
        return uv.new_zeros(P, V, 2), score.new_zeros(P, V)
    w = torch.where(real, score[idx], torch.zeros_like(score[idx]))
    return uv[idx], w
