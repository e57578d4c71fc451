"""Stage II inference API: ``Stage2Refiner(model)(frame, roots_like) -> RefinedPeople``.

Turns any association's output (Stage I roots, a solver's poses, a FramePrediction with
its per-view detection edges) into Stage II poses: detection anchors, batched refinement
over frames (:meth:`Stage2Model.refine_batch`), the anchored-views rule and the fallback to
the input pose. Shapes: P people, V views, J = 15 joints; world mm, image px.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.regression.anchors import OUTLIER_ANCHOR_PX, gather_anchors
from dispose.regression.model import (
    NUM_JOINTS,
    Refinement,
    Stage2Inputs,
    Stage2Model,
    load_stage2,
    roots_from_poses,
)
from dispose.solvers.completion import CompletionConfig, complete_single_view_joints
from dispose.threads import torch_threads


class RefinedPeople(NamedTuple):
    """Refiner output for one frame: poses (P, 15, 3) mm, valid (P, 15) bool (triangulated), scores (P,);
    single_view (P, 15) bool: not valid, placed on the ray of the one view that saw them; from_input
    (P, 15) bool: not valid, the input pose's joint kept (the fallback)."""

    poses: np.ndarray
    valid: np.ndarray
    scores: np.ndarray
    single_view: np.ndarray
    from_input: np.ndarray


class _Slots(NamedTuple):
    roots: np.ndarray  # (P, 3) mm
    ok: np.ndarray  # (P,) bool, usable root
    scores: np.ndarray  # (P,)
    poses: np.ndarray | None  # (P, 15, 3) input poses (fallback for joints Stage II cannot triangulate)
    edges: np.ndarray | None  # (P, V) detection per view, -1 = none
    valid: np.ndarray | None  # (P, 15) the input poses' triangulated (and finite) joints; None without poses


def _roots_like(roots_like: Any) -> _Slots:
    """Roots, validity, scores (+ poses and edges when given) of roots, poses or a FramePrediction-like object."""
    scores = getattr(roots_like, "scores", None)
    edges = getattr(roots_like, "edges", None)
    if hasattr(roots_like, "roots"):
        arr, valid = np.asarray(roots_like.roots, dtype=np.float64).reshape(-1, 3), None
    elif hasattr(roots_like, "poses"):
        arr, valid = np.asarray(roots_like.poses, dtype=np.float64), getattr(roots_like, "valid", None)
    else:
        arr, valid = np.asarray(roots_like, dtype=np.float64), None
    if arr.ndim == 3:
        roots, ok = roots_from_poses(arr, valid)
    elif arr.ndim == 2 and arr.shape[1] == 3:
        roots, ok = np.nan_to_num(arr), np.isfinite(arr).all(-1)
    else:
        raise DisposeInputError(f"roots must be (P, 3) or poses (P, 15, 3), got {arr.shape}", field="roots",
                                fix="pass Stage I roots, a FramePrediction or (P, 15, 3) poses")
    sc = np.ones(len(roots)) if scores is None else np.asarray(scores, dtype=np.float64).reshape(-1)
    poses = arr if arr.ndim == 3 else None
    if edges is not None:
        edges = np.asarray(edges, dtype=np.int64)
        if edges.ndim != 2 or edges.shape[0] != len(roots):
            raise DisposeInputError(f"edges must be (P={len(roots)}, V), got {edges.shape}", field="edges",
                                    fix="pass the association's (P, V) detection indices, -1 = none")
    joint_valid = None
    if poses is not None:
        joint_valid = np.isfinite(poses).all(-1)
        if valid is not None:
            joint_valid &= np.asarray(valid, dtype=bool).reshape(joint_valid.shape)
    return _Slots(roots, ok, sc, poses, edges, joint_valid)


class Stage2Refiner:
    """``refiner(frame, roots_like) -> RefinedPeople``: Stage II poses from any roots.

    ``roots_like``: (P, 3) roots, (P, 15, 3) poses (mid-hip taken) or an object with ``roots`` or
    ``poses`` (+ optional ``valid``, ``scores``, ``edges``), e.g. a FramePrediction of Stage I or a
    solver. Scores are passed through (1 when absent); slots without a usable root are dropped.

    With ``edges`` (P, V) (detection index per view, -1 = none) and a :class:`Frame`, the associated
    detections are the decoder's anchors (``anchor_mode="detections"``). Joints that no layer could
    triangulate take the input pose's joint (also an imputed one) when ``roots_like`` carries poses
    (``fallback_to_input``),
    else they keep the prior; ``valid`` marks the triangulated ones only.

    With anchors and input poses, a joint counts as triangulated only when at least
    ``min_anchored_views`` of the person's associated detections have it (score >= the decoder's
    ``anchor.min_score``): the decoder also "triangulates" joints seen in one associated view, from
    unanchored heatmap evidence, and such points are worse than the input's (e.g. the pipeline's
    single-view completion on the ray, :mod:`dispose.solvers.completion`). A joint with exactly one
    associated view is re-placed on that view's ray at the mean bone length from its trusted parent
    (the solution nearer Stage II's point; ``complete_single_view``), or keeps Stage II's point when
    no parent is trusted; joints of no associated view keep the input.

    With input poses, an associated detection's joint that lies more than ``outlier_anchor_px`` from the
    input pose's projection of that (triangulated) joint is no anchor: the decoder trusts its anchors
    (one joint 700 px off in one of five views moved Stage II's joint by 0.6-1.8 m, and one outside the
    image by up to 5.8 m), where the input's robust triangulation had already left that view out. After
    the decoder, only the anchors within ``outlier_anchor_px`` of the projection of Stage II's joint count
    for ``min_anchored_views`` and the single-view placement (an input joint that was not triangulated
    cannot screen its anchors: two disagreeing ones give no trusted joint).
    """

    def __init__(self, model: Stage2Model, threads: int | None = None, fallback_to_input: bool = True,
                 min_anchored_views: int = 2, complete_single_view: bool = True, batch_frames: int = 32,
                 outlier_anchor_px: float = OUTLIER_ANCHOR_PX):
        self.model = model.eval()
        self.threads = threads
        self.fallback_to_input = fallback_to_input
        # ours: the base triangulation's (and the decoder's) two-view minimum, applied to the associated
        # detections; 0 = trust every joint the decoder triangulated (the behaviour before)
        self.min_anchored_views = min_anchored_views
        # ours: joints of exactly one associated view: re-place on that view's ray at bone length
        self.complete_single_view = complete_single_view
        # ours: frames per batched model call in refine_batch (bounds the memory of the feature maps)
        self.batch_frames = max(1, int(batch_frames))
        # ours: anchor joints this far (px) from the input pose's projection are left out; 0 = keep all
        self.outlier_anchor_px = float(outlier_anchor_px)

    def __call__(self, frame: Frame | Stage2Inputs, roots_like: Any) -> RefinedPeople:
        return self.refine_batch([frame], [roots_like])[0]

    def refine_batch(self, frames: Sequence[Frame | Stage2Inputs], roots_likes: Sequence[Any]) -> list[RefinedPeople]:
        """``[self(f, r) for f, r in zip(frames, roots_likes)]``, with the model run on ``batch_frames``
        frames at a time (:meth:`Stage2Model.refine_batch`: one encoder and one decoder call per rig)."""
        if len(frames) != len(roots_likes):
            raise DisposeInputError(f"{len(frames)} frames but {len(roots_likes)} roots", field="roots_likes",
                                    fix="pass one roots-like (e.g. a FramePrediction) per frame")
        slots = [_roots_like(r) for r in roots_likes]
        anchors = [self._anchors(f, sl) for f, sl in zip(frames, slots)]
        outs: list[Refinement] = []
        with torch_threads(self.threads):
            for s in range(0, len(frames), self.batch_frames):
                e = s + self.batch_frames
                outs += self.model.refine_batch(frames[s:e], [sl.roots[sl.ok] for sl in slots[s:e]],
                                                anchors=anchors[s:e])
        return [self._finish(f, sl, a, o) for f, sl, a, o in zip(frames, slots, anchors, outs)]

    def _anchors(self, frame: Frame | Stage2Inputs, slots: _Slots) -> torch.Tensor | None:
        """(V, P_ok, J, 3) associated detections of the usable slots, or None (no edges / no Frame / no anchors)."""
        if slots.edges is None or not isinstance(frame, Frame) or self.model.cfg.decoder.anchor_mode == "none":
            return None
        anchors = gather_anchors([v.poses for v in frame.views], slots.edges[slots.ok], NUM_JOINTS)
        if slots.poses is None or self.outlier_anchor_px <= 0:
            return anchors
        return without_outlier_anchors(frame.cameras, anchors, slots.poses[slots.ok], slots.valid[slots.ok],
                                       self.outlier_anchor_px)

    def _finish(self, frame: Frame | Stage2Inputs, slots: _Slots, anchors: torch.Tensor | None,
                out: Refinement) -> RefinedPeople:
        """The model's refinement of one frame's usable slots, with the input fallbacks applied."""
        ok = slots.ok
        poses = out.poses.detach().cpu().numpy().astype(np.float64)
        valid = out.valid.cpu().numpy()
        single = use_input = np.zeros_like(valid)
        if self.fallback_to_input and slots.poses is not None:
            inputs = slots.poses[ok]
            filled = valid
            if anchors is not None and self.min_anchored_views > 0:
                poses, valid, filled = self._anchored_joints_only(frame.cameras, anchors, poses, valid, inputs)
            use_input = ~filled & np.isfinite(inputs).all(-1)
            poses = np.where(use_input[..., None], inputs, poses)
            single = filled & ~valid
        return RefinedPeople(poses, valid, slots.scores[ok], single, use_input)

    def _anchored_joints_only(self, cams: Cameras, anchors: torch.Tensor, poses: np.ndarray, valid: np.ndarray,
                              inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keep Stage II's joints triangulated from >= ``min_anchored_views`` associated detections that
        its joint fits (within ``outlier_anchor_px``).

        A joint seen in one associated view lies on that view's ray, but its depth along it is
        not measured: it is re-placed on the ray at bone length from its (Stage II) parent, the
        solution nearer Stage II's point (:func:`complete_single_view_joints`), as the pipeline does.
        A single-view joint without a trusted parent keeps Stage II's point. Returns (P, J, 3)
        poses, (P, J) ``valid`` (the kept joints of >= ``min_anchored_views`` views) and (P, J) ``filled`` (valid or single-view: not valid, but
        placed); the joints not filled (no associated view) are left to the input fallback.
        """
        min_score = self.model.cfg.decoder.anchor.min_score
        anchors = torch.as_tensor(anchors).detach().cpu().double()
        if self.outlier_anchor_px > 0:  # the anchors that Stage II's own joint does not fit do not count
            anchors = without_outlier_anchors(cams, anchors, poses, valid, self.outlier_anchor_px)
        det = anchors.numpy()  # (V, P, J, 3)
        seen = anchored_views(det, min_score)  # (P, J)
        known = valid & (seen >= self.min_anchored_views)
        if not self.complete_single_view:
            return poses, known, known
        single = valid & (seen == 1)
        start = np.where(known[..., None], poses, np.nan_to_num(inputs))
        completed_poses, completed = complete_single_view_joints(
            cams, det, start, known, poses, CompletionConfig(min_score=min_score), eligible=single)
        # single-view joints without a trusted parent cannot be re-placed: Stage II's point stands
        return np.where(completed[..., None], completed_poses, poses), known, known | single


def without_outlier_anchors(cams: Cameras, anchors: torch.Tensor, poses: np.ndarray, valid: np.ndarray,
                            max_px: float) -> torch.Tensor:
    """(V, P, J, 3) ``anchors`` with every joint farther than ``max_px`` from the projection of the
    person's (P, J, 3) world-mm joint ``poses`` (where ``valid`` (P, J) and in front of the camera) zeroed
    (score 0: no anchor)."""
    if anchors.shape[1] == 0:
        return anchors
    X = torch.as_tensor(np.nan_to_num(poses), dtype=cams.dtype)
    uv, depth = cams.project(X)  # (V, P, J, 2), (V, P, J)
    dist = (anchors[..., :2].to(uv.dtype) - uv).norm(dim=-1)
    known = torch.as_tensor(valid, dtype=torch.bool)[None] & (depth > 0)
    outlier = known & (anchors[..., 2] > 0) & (dist > max_px)
    if not bool(outlier.any()):
        return anchors
    return torch.where(outlier[..., None], torch.zeros_like(anchors), anchors)


def anchored_views(anchors: torch.Tensor | np.ndarray, min_score: float) -> np.ndarray:
    """(P, J) int: how many views' associated detections have each joint, from (V, P, J, 3) anchors."""
    scores = torch.as_tensor(anchors)[..., 2].detach().cpu().numpy()
    return (scores >= min_score).sum(0)


def make_stage2_refiner(checkpoint: str | Path | None = None, threads: int | None = None,
                        outlier_anchor_px: float = OUTLIER_ANCHOR_PX) -> Stage2Refiner:
    """A :class:`Stage2Refiner` of the checkpoint (default: the shipped one); see :func:`load_stage2`."""
    return Stage2Refiner(load_stage2(checkpoint), threads, outlier_anchor_px=outlier_anchor_px)
