"""COMPOSE-style training-free association: weighted exact cover on the pose hypergraph.

COMPOSE (the authors' pseudo-label engine) is not public; only the parameters DisPOSE
passes to it are known (release facts, section 8). This module implements our own
design with those parameters; the objective is derived in ``docs/solvers.md``:

1. Nodes are whole 2D detections (Panoptic-15); a detection takes part if its root
   score is ``>= root_min_conf``; joints below ``confidence_threshold`` get weight 0.
2. The hypergraph of :func:`dispose.assignment.hypergraph.build_hypergraph` (J = 15,
   ``pixel_threshold`` 1024 px^2 for Panoptic/Shelf, 4096 for Campus) gives every
   multi-view edge a cue ``z_e``; edges with ``z_e < hedge_conf_thresh`` are dropped.
3. Exact cover of the detections by person hypotheses: every selected hypothesis
   costs ``lam``; a multi-view edge with ``m_e`` detections earns ``m_e z_e``; a
   detection left alone is a single-view hypothesis earning ``single_hedge_score``.
   With singletons as slack this is a set packing of the multi-view edges with gain
   ``g_e = m_e (z_e - single_hedge_score + lam) - lam`` and ``A x <= 1`` per detection,
   solved exactly by ``scipy.optimize.milp`` (HiGHS); greedy fallback beyond
   ``max_milp_edges`` edges or when the solver fails (with a warning).
Triangulation of the selected people is left to
:func:`dispose.solvers.pose_triangulation.triangulate_people` (release thresholds).
"""
from __future__ import annotations

import math

import warnings
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix

from dispose.assignment.candidates import HIP_SHOULDER_RATIO, HIPS, SHOULDERS, detection_roots
from dispose.assignment.hypergraph import HypergraphConfig, build_hypergraph
from dispose.assignment.types import DUSTBIN, Association, Hypergraph
from dispose.data.frames import ViewDetections
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

@dataclass(frozen=True)
class ComposeConfig:
    """Parameters of :func:`solve_compose` (release: ``preparation/experiments/<dataset>_train.yaml``)."""

    # the release's triangulation_threshold 0.3 is PoseTriangulationConfig.confidence_threshold (the
    # association never reads it); files written before 2026-12-25 may hold it
    RETIRED_KEYS: ClassVar[tuple[str, ...]] = ("triangulation_threshold",)

    hedge_conf_thresh: float = 0.4  # release: multi-view edges with a lower cue are dropped
    single_hedge_score: float = 1.0  # release (1.15 for MM-OR): utility of a detection left alone
    lam: float = 2.5  # release: ILP penalty, here the cost of every selected person hypothesis
    pixel_threshold: float = 1024.0  # release: 1024 px^2 Panoptic/Shelf, 4096 Campus/MM-OR
    # ours: the hypergraph's mm^2 test (HypergraphConfig) on whole poses: off (inf). At 200^2 a field 25 m
    # away lost its 12 wrong detections, but rigs 40-90 m away with 3.5-4 px of detector noise broke people
    # into 3-view fragments (a helper: 220 ghosts against 21 with --keep-implausible, 145 s against 16 s),
    # since a whole pose's residual exceeds the px floor there (docs/results.md "Crowds beyond the slots")
    metric_threshold: float = math.inf
    metric_floor: float = HypergraphConfig.metric_floor  # ours: its px^2 floor (HypergraphConfig)
    cue_lambda: float = 0.01  # release: geometric cue lambda (per px^2)
    confidence_threshold: float = 0.3  # release: joints >= this score enter the geometric cue
    root_min_conf: float = 0.2  # release: detections whose root score is lower are ignored
    root_index: int = PANOPTIC15.root  # Panoptic-15 mid-hip
    # ours, as Stage I's nodes: a detection without the root and with one hip (plus both shoulders) is
    # usable, its root estimated by assignment.candidates.detection_roots; False = the release
    single_hip_fallback: bool = True
    hip_shoulder_ratio: float = HIP_SHOULDER_RATIO  # ours: measured, see assignment.candidates
    # ours: COMPOSE's pre-filter is unknown; "scaled" (4x pixel_threshold) is ~50x faster than the
    # DisPOSE release's pixel_threshold * V^2 on 2D poses, and loses no edge in our tests
    pairwise_mode: str = "scaled"
    max_edges: int = 200_000  # ours: hypergraph cap
    # ours: a frame holding a pairwise-compatible set of more detections than this (someone seen by more
    # cameras, or in a crowd several people) is grown by dominant extension (assignment.hypergraph; 12 cameras:
    # 3.9 s -> 43 ms per frame, mAP 99.92 -> 100.0, docs/results.md); 0 = every sub-edge
    max_exact_clique: int = 8
    force_greedy: bool = False  # ours: greedy packing instead of the exact milp
    max_milp_edges: int = 50_000  # ours: above this many candidate edges use greedy
    milp_time_limit_s: float = 30.0  # ours


@dataclass(frozen=True)
class ComposeResult:
    """Everything :func:`compose_frame` found in one frame.

    Attributes:
        association: P multi-view people (``scores`` = packing gain ``g_e``), best first.
        cues: (P,) geometric cue ``z_e`` of each person's hyperedge.
        d_geom: (P,) its weighted mean squared reprojection error, px^2.
        singles: (S, 2) long ``(view, detection)`` of usable detections left alone
            (single-view people).
        objective: sum of the gains.
        num_candidates: multi-view edges offered to the solver.
        truncated: the hypergraph support was capped.
        dominant: the hypergraph support was grown by dominant extension (``max_exact_clique``, or the cap).
    """

    association: Association
    cues: torch.Tensor
    d_geom: torch.Tensor
    singles: torch.Tensor
    objective: float
    num_candidates: int
    truncated: bool
    dominant: bool


def packing_gains(hg: Hypergraph, cfg: ComposeConfig) -> torch.Tensor:
    """(E,) float64 gain of selecting each edge; ``-inf`` for single-view and pruned edges."""
    m = hg.num_real.to(torch.float64)
    z = hg.cue.to(torch.float64)
    g = m * (z - cfg.single_hedge_score + cfg.lam) - cfg.lam
    usable = (hg.num_real >= 2) & (z >= cfg.hedge_conf_thresh) & (g > 0)
    return torch.where(usable, g, torch.full_like(g, -float("inf")))


def greedy_packing(edges: torch.Tensor, gains: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Indices of edges accepted in order of decreasing gain when disjoint from those accepted.

    Args:
        edges: (E, V) long global node ids or DUSTBIN; gains: (E,) (only finite, > 0 considered).
        num_nodes: M, the number of global nodes.
    """
    used = np.zeros(num_nodes, dtype=bool)
    chosen = []
    g = gains.numpy()
    for e in np.argsort(-g, kind="stable"):
        if not np.isfinite(g[e]) or g[e] <= 0:
            break
        ids = edges[e][edges[e] >= 0].numpy()
        if not used[ids].any():
            used[ids] = True
            chosen.append(int(e))
    return torch.tensor(sorted(chosen), dtype=torch.long)


def solve_packing(edges: torch.Tensor, gains: torch.Tensor, num_nodes: int, cfg: ComposeConfig = ComposeConfig()
                  ) -> tuple[torch.Tensor, str]:
    """Maximum-gain set of edges covering every node at most once.

    Args:
        edges: (E, V) long global node ids or DUSTBIN.
        gains: (E,) float; edges with non-finite or non-positive gain are never chosen.
        num_nodes: M, number of global nodes.

    Returns:
        (indices of the chosen edges, sorted; method ``"milp"`` or ``"greedy"``).
    """
    cand = torch.nonzero(torch.isfinite(gains) & (gains > 0))[:, 0]
    if cand.numel() == 0:
        return cand, "greedy" if cfg.force_greedy else "milp"
    if cfg.force_greedy:
        return cand[greedy_packing(edges[cand], gains[cand], num_nodes)], "greedy"
    if cand.numel() > cfg.max_milp_edges:
        warnings.warn(f"{cand.numel()} candidate edges exceed max_milp_edges={cfg.max_milp_edges}: greedy packing",
                      stacklevel=2)
        return cand[greedy_packing(edges[cand], gains[cand], num_nodes)], "greedy"
    sub = edges[cand]
    e_idx, v_idx = torch.nonzero(sub >= 0, as_tuple=True)
    A = coo_matrix((np.ones(e_idx.numel()), (sub[e_idx, v_idx].numpy(), e_idx.numpy())),
                   shape=(num_nodes, cand.numel())).tocsr()
    res = milp(c=-gains[cand].numpy(), constraints=LinearConstraint(A, -np.inf, 1.0),
               integrality=np.ones(cand.numel()), bounds=Bounds(0.0, 1.0),
               options={"time_limit": cfg.milp_time_limit_s, "disp": False})
    x = None if res.x is None else res.x > 0.5
    if x is None or (A @ x.astype(float) > 1.0 + 1e-9).any():
        warnings.warn(f"milp failed ({res.message}): greedy packing", stacklevel=2)
        return cand[greedy_packing(sub, gains[cand], num_nodes)], "greedy"
    if not res.success:
        warnings.warn(f"milp stopped before proving optimality ({res.message})", stacklevel=2)
    return cand[torch.from_numpy(np.nonzero(x)[0])], "milp"


def _detections(views: tuple[ViewDetections, ...], cfg: ComposeConfig) -> tuple[list, list, list]:
    """Per view: usable detection indices (n_v,), uv (n_v, J, 2), cue weights (n_v, J)."""
    keep, uv, w = [], [], []
    for v, det in enumerate(views):
        poses = torch.as_tensor(np.asarray(det.poses, dtype=np.float64))
        if poses.dim() != 3 or poses.shape[-1] != 3 or poses.shape[1] <= cfg.root_index:
            raise DisposeInputError(f"view {v}: poses must be (N, 15, 3) (x_px, y_px, score), got "
                                    f"{tuple(poses.shape)}", field="poses", fix="convert detections to Panoptic-15")
        finite = torch.isfinite(poses).all(-1)
        score = torch.where(finite, poses[..., 2], torch.zeros_like(poses[..., 2]))
        scored = torch.cat([poses[..., :2], score[..., None]], -1).numpy()  # non-finite joints: score 0
        root = detection_roots(scored, cfg.root_index, HIPS, SHOULDERS if cfg.single_hip_fallback else None,
                               cfg.hip_shoulder_ratio)
        idx = torch.nonzero(torch.from_numpy(root[:, 2]) >= cfg.root_min_conf)[:, 0]
        keep.append(idx)
        uv.append(torch.where(finite[idx, :, None], poses[idx, :, :2], torch.zeros_like(poses[idx, :, :2])))
        s = score[idx]
        w.append(torch.where(s >= cfg.confidence_threshold, s, torch.zeros_like(s)))
    return keep, uv, w


def compose_frame(cams: Cameras, views: tuple[ViewDetections, ...], cfg: ComposeConfig = ComposeConfig()
                  ) -> ComposeResult:
    """Associate the 2D poses of one frame into multi-view people (see the module docstring).

    Args:
        cams: V cameras.
        views: V :class:`ViewDetections` with Panoptic-15 ``poses`` (N_v, 15, 3) px + score.
        cfg: parameters.
    """
    V = cams.num_views
    if len(views) != V:
        raise DisposeInputError(f"{len(views)} views of detections for {V} cameras", field="views",
                                fix="pass one ViewDetections per camera (ViewDetections.empty() if none)")
    keep, uv, w = _detections(views, cfg)
    hg = build_hypergraph(cams, uv, w, HypergraphConfig(pixel_threshold=cfg.pixel_threshold,
                                                        metric_threshold=cfg.metric_threshold,
                                                        metric_floor=cfg.metric_floor, lam=cfg.cue_lambda,
                                                        pairwise_mode=cfg.pairwise_mode, max_edges=cfg.max_edges,
                                                        max_exact_clique=cfg.max_exact_clique))
    gains = packing_gains(hg, cfg)
    M = sum(hg.num_nodes)
    chosen, method = solve_packing(hg.global_edges(), gains, M, cfg)
    order = chosen[torch.argsort(-gains[chosen], stable=True)]
    local = hg.edges[order]
    edges = torch.full_like(local, DUSTBIN)
    for v in range(V):
        real = local[:, v] >= 0
        edges[real, v] = keep[v][local[real, v]]
    g = hg.global_edges()[order]
    covered = torch.zeros(M, dtype=torch.bool)
    covered[g[g >= 0]] = True
    single = torch.nonzero(~covered)[:, 0]
    singles = torch.stack([hg.node_view[single], torch.cat(keep)[single]], 1) if M else torch.zeros(0, 2).long()
    scores = gains[order]
    assoc = Association(edges=edges, scores=scores, method=f"compose-{method}")
    return ComposeResult(association=assoc, cues=hg.cue[order].to(torch.float64), d_geom=hg.d_geom[order],
                         singles=singles, objective=float(scores.sum()),
                         num_candidates=int(torch.isfinite(gains).sum()), truncated=hg.truncated,
                         dominant=hg.dominant)


def solve_compose(cams: Cameras, views: tuple[ViewDetections, ...], cfg: ComposeConfig = ComposeConfig()
                  ) -> Association:
    """The multi-view people of :func:`compose_frame` (``method`` ``compose-milp`` or ``compose-greedy``)."""
    return compose_frame(cams, views, cfg).association
