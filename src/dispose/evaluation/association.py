"""Discrete cross-view association errors (paper: "99.3 % correct hyperedges, 9.9 % frames").

Not in the authors' release; this follows the paper's wording ("comparing each
predicted hyperedge against ground-truth correspondences").

Per frame the input is the accepted hyperedges ``edges`` (E, V): ``edges[e, v]`` is
a detection index within view v or ``DUSTBIN`` (-1), and, per view, the GT person
id of every detection (-1 = false positive / unknown, e.g. a detection not matched
to any GT person).

* A hyperedge is **correct** iff all its real detections carry the same GT id and
  that id is not -1 (a singleton edge of a GT-matched detection is correct). It is
  wrong either because it contains a -1 detection (``num_edges_with_unknown``) or
  because it mixes several GT persons (``num_edges_mixed``; an edge can be both).
* ``frame_error_rate`` = share of frames with >= 1 wrong hyperedge (all added frames
  are in the denominator, also those without edges).
* Completeness (optional diagnostics): for every GT person seen in at least
  ``min_person_views`` views of a frame, the best edge is the one covering most of
  the views where the person was detected; completeness = covered / detected views.
  ``frame_imperfect_rate`` counts frames with a wrong edge *or* an incompletely
  associated person; it is the stricter reading of "frames with >= 1 wrong association".

Dimension legend: E hyperedges of a frame, V views, N_v detections of view v.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from dispose.errors import DisposeInputError
from dispose.evaluation.pose_metrics import json_float

UNKNOWN_ID = -1  # GT id of a detection that matches no GT person
DUSTBIN = -1  # = dispose.assignment.types.DUSTBIN (kept here so this module stays numpy-only)


@dataclass(frozen=True)
class AssociationConfig:
    """Which GT persons enter the completeness diagnostics."""

    # our choice: a person detected in one view has nothing to associate (the release decoder drops
    # edges with < 2 real views, release decode.py)
    min_person_views: int = 2


@dataclass(frozen=True)
class AssociationResult:
    """Association error statistics (fractions in [0, 1]).

    Attributes:
        num_frames, num_edges: frames added, predicted hyperedges over all frames.
        num_correct_edges: edges whose detections all belong to one GT person.
        num_edges_with_unknown: edges containing a detection with GT id -1.
        num_edges_mixed: edges containing detections of >= 2 distinct GT persons.
        correct_edge_rate: ``num_correct_edges / num_edges`` (NaN without edges).
        num_frames_with_error: frames with >= 1 wrong edge; ``frame_error_rate`` = that / num_frames.
        num_persons: GT person instances with >= ``min_person_views`` detected views.
        mean_completeness: mean over those persons of covered / detected views of the best edge.
        num_frames_imperfect: frames with a wrong edge or a person with completeness < 1;
            ``frame_imperfect_rate`` = that / num_frames.
    """

    num_frames: int
    num_edges: int
    num_correct_edges: int
    num_edges_with_unknown: int
    num_edges_mixed: int
    correct_edge_rate: float
    num_frames_with_error: int
    frame_error_rate: float
    num_persons: int
    mean_completeness: float
    num_frames_imperfect: int
    frame_imperfect_rate: float

    def to_json_dict(self) -> dict:
        """Plain JSON-safe dict (non-finite numbers as ``None``)."""
        return {k: (json_float(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


class FrameAssociation(NamedTuple):
    """Per-frame outcome.

    Attributes:
        correct: (E,) bool, all real detections of the edge belong to one GT person.
        with_unknown: (E,) bool, the edge contains a detection with GT id -1.
        mixed: (E,) bool, the edge contains detections of >= 2 GT persons.
        completeness: GT id -> covered / detected views of its best edge (persons with
            >= ``min_person_views`` detected views only).
    """

    correct: np.ndarray
    with_unknown: np.ndarray
    mixed: np.ndarray
    completeness: dict[int, float]


def _edge_ids(edges: np.ndarray, det_ids: Sequence[np.ndarray]) -> np.ndarray:
    """(E, V) GT id of each edge entry; dustbin entries get a sentinel below every id."""
    out = np.full(edges.shape, np.iinfo(np.int64).min, dtype=np.int64)
    for v, ids in enumerate(det_ids):
        real = edges[:, v] != DUSTBIN
        out[real, v] = ids[edges[real, v]]
    return out


def _check_frame(edges, det_person_ids) -> tuple[np.ndarray, list[np.ndarray]]:
    det_ids = [np.asarray(ids, dtype=np.int64).reshape(-1) for ids in det_person_ids]
    edges = np.asarray(edges, dtype=np.int64)
    if edges.size == 0:
        edges = edges.reshape(0, len(det_ids))
    if edges.ndim != 2 or edges.shape[1] != len(det_ids):
        raise DisposeInputError(f"edges must be (E, V) with V = {len(det_ids)} views, got {edges.shape}",
                                field="edges", fix="pass one column per view, -1 for the dustbin")
    for v, ids in enumerate(det_ids):
        col = edges[:, v]
        bad = (col != DUSTBIN) & ((col < 0) | (col >= len(ids)))
        if np.any(bad):
            raise DisposeInputError(f"view {v}: detection index {int(col[bad][0])} outside 0..{len(ids) - 1}",
                                    field="edges", fix="index detections within their view; -1 = dustbin")
        if np.any(ids < UNKNOWN_ID):
            raise DisposeInputError(f"view {v}: GT ids must be >= -1", field="det_person_ids",
                                    fix="use -1 for false positives / unknown detections")
    if np.any((edges != DUSTBIN).sum(axis=1) == 0):
        raise DisposeInputError("an edge has no real detection", field="edges",
                                fix="drop all-dustbin rows (e.g. the Sinkhorn fallback edge) before evaluating")
    return edges, det_ids


def frame_association(edges, det_person_ids, config: AssociationConfig = AssociationConfig()) -> FrameAssociation:
    """Evaluate one frame.

    Args:
        edges: (E, V) int, detection index per view or -1 (dustbin).
        det_person_ids: V arrays (N_v,) of GT person ids, -1 = false positive / unknown.
        config: :class:`AssociationConfig`.

    Returns:
        :class:`FrameAssociation`.
    """
    edges, det_ids = _check_frame(edges, det_person_ids)
    ids = _edge_ids(edges, det_ids)
    real = edges != DUSTBIN
    with_unknown = np.any(real & (ids == UNKNOWN_ID), axis=1)
    known = real & (ids != UNKNOWN_ID)
    lo = np.where(known, ids, np.iinfo(np.int64).max).min(axis=1)
    hi = np.where(known, ids, UNKNOWN_ID).max(axis=1)
    mixed = np.any(known, axis=1) & (lo != hi)
    correct = ~with_unknown & ~mixed
    completeness: dict[int, float] = {}
    persons = np.unique(np.concatenate(det_ids)) if det_ids else np.zeros(0, np.int64)
    for p in persons[persons != UNKNOWN_ID].tolist():
        views = np.array([np.any(ids_v == p) for ids_v in det_ids])
        if views.sum() < config.min_person_views:
            continue
        best = int((ids == p).sum(axis=1).max()) if len(edges) else 0  # views covered by the best edge
        completeness[p] = best / int(views.sum())
    return FrameAssociation(correct, with_unknown, mixed, completeness)


class AssociationEvaluator:
    """Accumulates frames and computes :class:`AssociationResult`.

    >>> ev = AssociationEvaluator()
    >>> ev.add_frame([[0, 0], [1, -1]], [[5, 6], [5]])
    >>> r = ev.result()
    >>> r.num_edges, r.num_correct_edges, r.frame_error_rate
    (2, 2, 0.0)
    """

    def __init__(self, config: AssociationConfig = AssociationConfig()) -> None:
        self.config = config
        self._frames = self._edges = self._correct = self._unknown = self._mixed = 0
        self._frames_err = self._frames_imperfect = 0
        self._completeness: list[float] = []

    def add_frame(self, edges, det_person_ids) -> None:
        """Add one frame; see :func:`frame_association` for the arguments."""
        correct, unknown, mixed, completeness = frame_association(edges, det_person_ids, self.config)
        self._frames += 1
        self._edges += len(correct)
        self._correct += int(correct.sum())
        self._unknown += int(unknown.sum())
        self._mixed += int(mixed.sum())
        wrong = bool(np.any(~correct))
        self._frames_err += wrong
        self._frames_imperfect += wrong or any(c < 1.0 for c in completeness.values())
        self._completeness.extend(completeness.values())

    def result(self) -> AssociationResult:
        def rate(n: int, d: int) -> float:
            return n / d if d else math.nan

        return AssociationResult(
            num_frames=self._frames, num_edges=self._edges, num_correct_edges=self._correct,
            num_edges_with_unknown=self._unknown, num_edges_mixed=self._mixed,
            correct_edge_rate=rate(self._correct, self._edges), num_frames_with_error=self._frames_err,
            frame_error_rate=rate(self._frames_err, self._frames), num_persons=len(self._completeness),
            mean_completeness=float(np.mean(self._completeness)) if self._completeness else math.nan,
            num_frames_imperfect=self._frames_imperfect,
            frame_imperfect_rate=rate(self._frames_imperfect, self._frames))
