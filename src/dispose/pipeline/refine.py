"""Stage II on top of any association method: ``with_stage2(method, refiner) -> method``.

The base method (Stage I, or a training-free solver) gives people with their
associated detections (``FramePrediction.edges``); Stage II refines each person from
its root, anchored on those detections, and keeps the base method's scores, edges
and face points. People whose root cannot be found keep the base pose.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from dispose.data.duplicates import DuplicateConfig, without_duplicates
from dispose.data.frames import Frame
from dispose.pipeline.methods import Method
from dispose.pipeline.output import FramePrediction
from dispose.regression.model import roots_from_poses
from dispose.regression.refiner import RefinedPeople, Stage2Refiner


def refine_prediction(frame: Frame, pred: FramePrediction, refiner: Stage2Refiner) -> FramePrediction:
    """``pred`` with its poses replaced by Stage II's, for every person with a usable root."""
    return refine_predictions([frame], [pred], refiner)[0]


def refine_predictions(frames: Sequence[Frame], preds: Sequence[FramePrediction],
                       refiner: Stage2Refiner) -> list[FramePrediction]:
    """:func:`refine_prediction` of many frames, refined in batches (:meth:`Stage2Refiner.refine_batch`)."""
    usable = [roots_from_poses(p.poses, p.valid)[1] if p.poses.shape[0] else None for p in preds]  # (P,) each
    todo = [i for i, ok in enumerate(usable) if ok is not None and ok.any()]
    out = list(preds)
    refined = refiner.refine_batch([frames[i] for i in todo], [preds[i] for i in todo])
    for i, r in zip(todo, refined):
        out[i] = _merge(preds[i], usable[i], r)
    return out


def _merge(pred: FramePrediction, ok: np.ndarray, refined: RefinedPeople) -> FramePrediction:
    """``pred`` with Stage II's poses for its people of usable roots ``ok`` (P,) (valid: either one's)."""
    poses = pred.poses.copy()
    valid = (pred.valid.copy() if pred.valid is not None else np.ones(poses.shape[:2], bool))
    poses[ok] = refined.poses
    valid[ok] = valid[ok] | refined.valid
    # single-view joints: Stage II's own, and the input's completions that Stage II kept as its fallback
    completed = pred.completed.copy() if pred.completed is not None else np.zeros(poses.shape[:2], bool)
    completed[ok] = (completed[ok] & refined.from_input) | refined.single_view
    return replace(pred, poses=poses, valid=valid, completed=completed & ~valid)


class Stage2On:
    """A method that runs ``base`` and refines its people with Stage II.

    When ``base`` has ``predict_batch`` (Stage I associates many frames in one batched run),
    so does this method; Stage II then refines the frames in batches too (one encoder and one
    decoder call per ``refiner.batch_frames`` frames of one rig).
    """

    def __init__(self, base: Method, refiner: Stage2Refiner, duplicates: DuplicateConfig = DuplicateConfig()):
        self.base, self.refiner, self.duplicates = base, refiner, duplicates
        if hasattr(base, "predict_batch"):
            self.predict_batch = self._predict_batch

    def __call__(self, frame: Frame) -> FramePrediction:
        frame = without_duplicates(frame, self.duplicates)  # base and Stage II read the same detections
        return refine_prediction(frame, self.base(frame), self.refiner)

    def _predict_batch(self, frames: Sequence[Frame]) -> list[FramePrediction]:
        frames = [without_duplicates(f, self.duplicates) for f in frames]
        return refine_predictions(frames, self.base.predict_batch(frames), self.refiner)


def with_stage2(base: Method, refiner: Stage2Refiner, duplicates: DuplicateConfig = DuplicateConfig()) -> Method:
    """``base`` followed by Stage II refinement (see :class:`Stage2On`); ``duplicates``: the base
    method's duplicate rule (``PipelineConfig.duplicates``), so that Stage II reads the same detections."""
    return Stage2On(base, refiner, duplicates)
