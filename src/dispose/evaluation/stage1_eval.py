"""Stage I evaluation: roots, association errors and ablations of the projected diffusion.

Everything here is *evaluation*: it may read ground truth, but only to score. Methods
never see it. Three ingredients:

* **GT roots** (:func:`gt_roots`): Panoptic-15 GT roots are the mid-hip (joint 2). Shelf /
  Campus GT (``shelf14``) has no mid-hip, so its root is the mean of the two GT hips.
* **Detection identities** (:func:`detection_ids`): synthetic and simulated detections
  carry the simulator's person ids. Real detections (Shelf BODY25) have none, so each
  detection is labelled with the GT actor matched to it by the evaluation-only oracle
  matching (:func:`dispose.evaluation.oracle.detection_gt_costs`: mean px to the projected
  GT, Hungarian per view, <= ``max_mean_px``); unmatched detections get -1 (a false positive).
* **Sampler variants** (:func:`sample_variant`) for the ablations, all with the same weights:
  ``projected`` (the model's DDIM sampler), ``unconstrained`` (the same DDIM update with no
  Sinkhorn projection in the steps and no self-correction, one final projection),
  ``direct`` (one denoiser call at t = 0 from the uniform mass, then the final projection)
  and ``direct-open-gate`` (the same call with alpha_bar = 0, i.e.
  :meth:`DirectRegressionHead.predict` on the trained denoiser).

The driver of the tables is ``python -m dispose.experiments.stage1`` (:mod:`dispose.experiments.stage1`).

Dimension legend: B frames, V views, N_v detections of view v, P GT people, K predicted
people, E hyperedges. World mm.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple, Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from dispose.assignment.denoiser import DirectRegressionHead
from dispose.assignment.diffusion import ddim_update, embed, time_grid
from dispose.assignment.model import (PreparedFrame, Stage1Batch, Stage1Model, Stage1Output, check_batch_size,
                                      collate)
from dispose.assignment.sinkhorn import build_plan, run_sinkhorn
from dispose.checks import check_choice
from dispose.data.frames import Frame, GroundTruth
from dispose.data.skeletons import PANOPTIC15, SHELF14
from dispose.errors import DisposeInputError
from dispose.evaluation.association import AssociationEvaluator, AssociationResult
from dispose.evaluation.oracle import OracleConfig, detection_gt_costs
from dispose.evaluation.root_metrics import RootEvalResult, RootEvaluator
from dispose.assignment.types import Association

VARIANTS = ("projected", "unconstrained", "direct", "direct-open-gate")
SHELF_HIPS = (SHELF14.joints.index("r_hip"), SHELF14.joints.index("l_hip"))


# ----------------------------------------------------------------------------- ground truth
def gt_roots(gt: GroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """GT roots (P, 3) mm and validity (P,): Panoptic-15 mid-hip, or the mean of the Shelf14 hips."""
    poses, vis = np.asarray(gt.poses, np.float64), np.asarray(gt.visible, bool)
    if gt.joint_set == "panoptic15":
        return poses[:, PANOPTIC15.root], vis[:, PANOPTIC15.root]
    if gt.joint_set == "shelf14":
        hips = list(SHELF_HIPS)
        return poses[:, hips].mean(1), vis[:, hips].all(1)
    raise DisposeInputError(f"no root for GT joint set '{gt.joint_set}'", field="gt.joint_set",
                            fix="use panoptic15 or shelf14 ground truth")


def oracle_detection_ids(frame: Frame, cfg: OracleConfig = OracleConfig()) -> list[np.ndarray]:
    """EVALUATION ONLY: per view, (N_v,) the GT actor id (``gt.ids``) matched to each detection, -1 if none."""
    ids = np.asarray(frame.gt.ids, np.int64)
    out = []
    for cost in detection_gt_costs(frame):  # (N_v, A) mean px
        lab = np.full(cost.shape[0], -1, np.int64)
        if cost.size:
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e12))
            ok = cost[rows, cols] <= cfg.max_mean_px
            lab[rows[ok]] = ids[cols[ok]]
        out.append(lab)
    return out


def detection_ids(frame: Frame, cfg: OracleConfig = OracleConfig()) -> tuple[list[np.ndarray], str]:
    """Per-view detection identities and where they came from (``"simulator"`` or ``"oracle matching"``)."""
    if all(v.person_ids is not None for v in frame.views):
        return [np.asarray(v.person_ids, np.int64) for v in frame.views], "simulator"
    if frame.gt is None:
        raise DisposeInputError(f"frame {frame.index} has neither detection ids nor GT", field="gt",
                                fix="evaluate association only on frames with ground truth")
    return oracle_detection_ids(frame, cfg), "oracle matching"


# ----------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class FrameResult:
    """What one method produced for one frame, for scoring.

    Attributes:
        roots: (K, 3) mm; scores: (K,) (> 0 = evaluated).
        edges: (E, V) the method's raw association (detection rows, -1 = dustbin), before any
            triangulation / anatomy filter.
    """

    roots: np.ndarray
    scores: np.ndarray
    edges: np.ndarray


class RootAssociationScores(NamedTuple):
    """Root metrics and association errors of a run, and where the detection ids came from.

    ``association_annotated`` scores only the edges with at least one detection of an
    annotated GT person (Shelf annotates only some of the people in a frame; edges made
    entirely of unannotated people's detections cannot be judged). Within those edges an
    unmatched detection still makes the edge wrong.
    """

    root: RootEvalResult
    association: AssociationResult
    id_source: str
    association_annotated: AssociationResult


def annotated_edges(edges: np.ndarray, det_ids: Sequence[np.ndarray]) -> np.ndarray:
    """(E', V) the edges of ``edges`` (E, V) that hold at least one detection with a GT id >= 0."""
    edges = np.asarray(edges, np.int64).reshape(-1, len(det_ids))
    keep = np.zeros(edges.shape[0], bool)
    for v, ids in enumerate(det_ids):
        real = edges[:, v] >= 0
        keep[real] |= np.asarray(ids)[edges[real, v]] >= 0
    return edges[keep]


def real_edges(assoc: Association) -> np.ndarray:
    """(E, V) edges of an association without all-dustbin rows."""
    e = assoc.edges.detach().cpu().numpy().astype(np.int64)
    return e[(e >= 0).any(1)] if e.size else e.reshape(0, assoc.edges.shape[1])


def score_roots_and_association(frames: Sequence[Frame], results: Sequence[FrameResult],
                                oracle_cfg: OracleConfig = OracleConfig()) -> RootAssociationScores:
    """Root AP / Recall@500 / MDE against :func:`gt_roots` and association errors against :func:`detection_ids`."""
    if len(frames) != len(results):
        raise DisposeInputError(f"{len(frames)} frames but {len(results)} results", field="results",
                                fix="pass one result per frame")
    root_ev, assoc_ev, annotated_ev = RootEvaluator(), AssociationEvaluator(), AssociationEvaluator()
    sources = set()
    for frame, r in zip(frames, results):
        if frame.gt is None:
            continue
        roots, valid = gt_roots(frame.gt)
        root_ev.add_frame(r.roots.reshape(-1, 3), r.scores.reshape(-1), roots, valid)
        ids, src = detection_ids(frame, oracle_cfg)
        sources.add(src)
        assoc_ev.add_frame(r.edges, ids)
        annotated_ev.add_frame(annotated_edges(r.edges, ids), ids)
    return RootAssociationScores(root_ev.result(), assoc_ev.result(), " + ".join(sorted(sources)) or "none",
                                 annotated_ev.result())


def stage1_frame_result(out: Stage1Output) -> FrameResult:
    """The Stage I decoded roots (triangulated from the associated root nodes) and association."""
    return FrameResult(out.decoding.roots.detach().cpu().numpy().reshape(-1, 3),
                       out.decoding.scores.detach().cpu().numpy().astype(np.float64).reshape(-1),
                       real_edges(out.association))


# ----------------------------------------------------------------------------- sampler variants
def _final_projection(model: Stage1Model, batch: Stage1Batch, u: torch.Tensor, iters: int) -> torch.Tensor:
    plan = build_plan(batch.support, model.cfg.sinkhorn)
    return run_sinkhorn(plan, embed(u.double(), model.cfg.diffusion), iters).exp()


def unconstrained_ddim(model: Stage1Model, batch: Stage1Batch, feat: torch.Tensor) -> torch.Tensor:
    """ABLATION: deterministic DDIM in log-mass space with no projection except a final one; x0 (E,).

    The state starts at u = 0 (x = 1 on every edge), each step feeds x = exp(u) (clipped
    by ``embed``) to the denoiser, and there is no self-correction (it is a projection).
    """
    d = model.cfg.diffusion
    cache = model.denoiser.precompute(feat, batch.layout, batch.cue)
    ab = model.alpha_bar.double()
    u = torch.zeros(batch.support.num_edges, dtype=torch.float64)
    grid = time_grid(d)
    for t, t_next in zip(grid[:-1], grid[1:]):
        tt = torch.full((batch.num_frames,), int(t), dtype=torch.long)
        raw = model.denoiser(None, None, u.exp().float(), None, tt, alpha_bar_t=model.alpha_bar[tt], cache=cache)
        u_hat = raw.double().clamp(-d.clip, d.clip)
        u = embed(ddim_update(u, u_hat, ab[t], ab[t_next], 0.0, d.alpha_bar_floor)[0], d)
    return _final_projection(model, batch, u, model.cfg.sinkhorn.num_iters)


def direct_regression(model: Stage1Model, batch: Stage1Batch, feat: torch.Tensor, open_gate: bool) -> torch.Tensor:
    """ABLATION: one denoiser call at t = 0 from the uniform mass, then the final projection; x0 (E,).

    ``open_gate=False`` uses the schedule's alpha_bar(0) (= 1, as the weights saw t = 0 in
    training); ``open_gate=True`` uses alpha_bar = 0, i.e. :meth:`DirectRegressionHead.predict`.
    """
    if open_gate:
        raw = DirectRegressionHead.predict(model.denoiser, feat, batch.layout, batch.cue)
    else:
        x = batch.cue.new_full((batch.support.num_edges,), model.cfg.denoiser.uniform_mass)
        t = torch.zeros(batch.num_frames, dtype=torch.long)
        raw = model.denoiser(feat, batch.layout, x, batch.cue, t, alpha_bar_t=model.alpha_bar[t])
    return _final_projection(model, batch, raw.clamp(-model.cfg.diffusion.clip, model.cfg.diffusion.clip),
                             model.cfg.sinkhorn.num_iters)


def with_sampling(model: Stage1Model, steps: int | None = None, sinkhorn_iters: int | None = None) -> Stage1Model:
    """A shallow copy of ``model`` (same weights) with ``steps`` DDIM steps and ``sinkhorn_iters`` = L.

    Sweeps follow the release: L for the final projection, max(1, L // 2) for every other one.
    """
    cfg = model.cfg
    if steps is not None:
        cfg = replace(cfg, diffusion=replace(cfg.diffusion, sampling_steps=int(steps)))
    if sinkhorn_iters is not None:
        cfg = replace(cfg, sinkhorn=cfg.sinkhorn.with_sweeps(sinkhorn_iters))
    out = copy.copy(model)
    out.cfg = cfg
    return out


@torch.inference_mode()
def sample_variant(model: Stage1Model, batch: Stage1Batch, variant: str = "projected") -> torch.Tensor:
    """x0 (E,) float64 of a batch with one of :data:`VARIANTS` (same weights for all)."""
    check_choice(variant, VARIANTS, "variant")
    if batch.support.num_edges == 0:
        return torch.zeros(0, dtype=torch.float64)
    if variant == "projected":
        return model.sample(batch)
    feat = model.encode_nodes(batch)
    if variant == "unconstrained":
        return unconstrained_ddim(model, batch, feat)
    return direct_regression(model, batch, feat, open_gate=variant == "direct-open-gate")


def associate_variant(model: Stage1Model, prepared: Sequence[PreparedFrame], variant: str = "projected",
                      batch_size: int = 32) -> tuple[list[Stage1Output], float]:
    """Stage I outputs of prepared frames with a sampler variant, and the sampling+decoding seconds
    (``model``'s train/eval mode is restored)."""
    batch_size = check_batch_size(batch_size)
    outs: list[Stage1Output] = []
    seconds = 0.0
    was_training = model.training
    model.eval()
    try:
        for s in range(0, len(prepared), batch_size):
            chunk = prepared[s: s + batch_size]
            batch = collate([p.graph for p in chunk], model.cfg)
            t0 = time.perf_counter()
            outs += model.decode_batch(chunk, batch, sample_variant(model, batch, variant))
            seconds += time.perf_counter() - t0
    finally:
        model.train(was_training)
    return outs, seconds


def timed(fn: Callable[[], object]) -> tuple[object, float]:
    """(fn(), wall seconds)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


__all__ = ["VARIANTS", "FrameResult", "RootAssociationScores", "annotated_edges", "associate_variant", "detection_ids",
           "direct_regression", "gt_roots", "oracle_detection_ids", "real_edges", "sample_variant",
           "score_roots_and_association", "stage1_frame_result", "timed", "unconstrained_ddim", "with_sampling"]
