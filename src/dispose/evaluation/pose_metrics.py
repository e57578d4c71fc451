"""VoxelPose-protocol detection metrics for multi-person 3D pose: AP@t, Recall@500, MPJPE@500.

This is the protocol every peer in the paper's Panoptic table uses (VoxelPose
``_eval_list_to_ap`` / ``_eval_list_to_mpjpe``; the DisPOSE release
``src/metrics/regression_metrics.py``), written as small pure functions over a
pool of *records*, plus an accumulator that builds the pool frame by frame.

Dimension legend: K predicted persons of a frame, P ground-truth (GT) persons of
a frame, J joints, R pooled records (one per valid prediction of a frame with GT).
All distances are in mm.

Protocol (see docs/metrics.md for the full statement):

1. Per frame, every valid prediction (``score > score_threshold``) is assigned to
   its nearest GT by MPJPE over that GT's visible joints (ties: the first GT).
   The record is ``(d, score, global GT id)``. Frames without GT are skipped
   (their predictions never count); frames without predictions still add their
   GT persons to ``N_gt``.
2. AP at threshold t: records sorted by score, descending, *stable*; a record is
   a TP if ``d < t`` (strict) and its GT id is still unused; every other record
   is an FP (a record with ``d >= t`` does not use its GT). Cumulative TP/FP give
   ``recall = TP/(N_gt + 1e-5)``, ``precision = TP/(TP + FP + 1e-5)``; precision
   is made monotone from the end; AP is the all-point interpolated area with
   recall padded ``[0, ..., 1]`` and precision ``[0, ..., 0]``.
3. Recall@500 = distinct GT ids with some record ``d < 500`` divided by ``N_gt``.
   MPJPE@500 = mean ``d`` over the greedy TPs at 500 mm (``inf`` if none).

>>> res = average_precision([10.0, 30.0], [0.9, 0.8], [0, 1], num_gt=2, threshold=25)
>>> round(res.ap, 4), round(res.recall, 4)
(0.5, 0.5)
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from dispose.checks import check_shape
from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class DetectionEvalConfig:
    """Thresholds of the VoxelPose detection protocol (pose and root level)."""

    # VoxelPose lib/dataset/panoptic.py evaluate(); release regression_metrics.py `thresholds`
    thresholds_mm: tuple[float, ...] = (25, 50, 75, 100, 125, 150)
    # VoxelPose `_eval_list_to_recall(..., 500)` / `_eval_list_to_mpjpe(..., 500)`; "Recall@500", "MPJPE@500"
    recall_threshold_mm: float = 500.0
    # release regression_metrics.py: predictions with confidence <= 0 are skipped
    score_threshold: float = 0.0
    # VoxelPose `_eval_list_to_ap`: recall = tp / (total_gt + 1e-5), precision = tp / (tp + fp + 1e-5)
    eps: float = 1e-5


class ThresholdAP(NamedTuple):
    """AP at one threshold and the final recall of the same routine (both in [0, 1])."""

    ap: float
    recall: float


class DetectionSummary(NamedTuple):
    """Everything the protocol derives from a record pool."""

    ap: dict[float, float]
    recall: dict[float, float]
    map: float
    recall500: float
    mean_distance: float


# ----------------------------------------------------------------------------- pure functions
def _as_records(d, scores, gt_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(d, dtype=np.float64).reshape(-1)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    gt_ids = np.asarray(gt_ids).reshape(-1)
    if not (len(d) == len(scores) == len(gt_ids)):
        raise DisposeInputError(f"records disagree in length: d {len(d)}, scores {len(scores)}, gt_ids {len(gt_ids)}",
                                field="records", fix="pass one distance, score and GT id per record")
    if not np.all(np.isfinite(scores)):
        raise DisposeInputError("scores contain NaN or inf", field="scores", fix="pass finite confidences")
    if np.any(np.isnan(d)):
        raise DisposeInputError("distances contain NaN", field="d", fix="use inf for unreachable GT, never NaN")
    return d, scores, gt_ids.astype(np.int64)


def score_order(scores) -> np.ndarray:
    """Indices sorting ``scores`` descending; stable, so equal scores keep record order."""
    return np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")


def _greedy_tp_sorted(d_sorted: np.ndarray, ids_sorted: np.ndarray, threshold: float) -> np.ndarray:
    """(R,) bool TP flags of score-sorted records: first record per GT id among those with d < t."""
    tp = np.zeros(len(d_sorted), dtype=bool)
    close = np.flatnonzero(d_sorted < threshold)
    if len(close):
        _, first = np.unique(ids_sorted[close], return_index=True)
        tp[close[first]] = True
    return tp


def greedy_true_positives(d, scores, gt_ids, threshold: float) -> np.ndarray:
    """(R,) bool, in input order: the records the score-ordered greedy procedure makes TPs at ``threshold``."""
    d, scores, gt_ids = _as_records(d, scores, gt_ids)
    order = score_order(scores)
    tp = np.zeros(len(d), dtype=bool)
    tp[order] = _greedy_tp_sorted(d[order], gt_ids[order], threshold)
    return tp


def average_precision(d, scores, gt_ids, num_gt: int, threshold: float, eps: float = 1e-5) -> ThresholdAP:
    """All-point interpolated AP and final recall at ``threshold`` mm (VoxelPose ``_eval_list_to_ap``).

    Args:
        d: (R,) distance of each record to its nearest GT, mm.
        scores: (R,) record confidences (higher first; ties keep record order).
        gt_ids: (R,) globally unique id of each record's nearest GT.
        num_gt: total GT persons over all evaluated frames (``N_gt``).
        threshold: strict distance threshold t (``d < t``), mm.
        eps: the protocol's ``1e-5`` added to both denominators.

    Returns:
        ``ThresholdAP(ap, recall)``; ``(0, 0)`` for an empty pool, NaN for both when ``num_gt == 0``.
    """
    d, scores, gt_ids = _as_records(d, scores, gt_ids)
    if num_gt <= 0:
        if len(d):
            raise DisposeInputError(f"{len(d)} records but num_gt = {num_gt}", field="num_gt",
                                    fix="count every GT person of the evaluated frames")
        return ThresholdAP(math.nan, math.nan)
    order = score_order(scores)
    tp = _greedy_tp_sorted(d[order], gt_ids[order], threshold).astype(np.float64)
    tp_cum = np.cumsum(tp)
    fp_cum = np.cumsum(1.0 - tp)
    recall = tp_cum / (num_gt + eps)
    precision = tp_cum / (tp_cum + fp_cum + eps)
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # running max from the end
    r = np.concatenate(([0.0], recall, [1.0]))
    p = np.concatenate(([0.0], precision, [0.0]))
    change = np.flatnonzero(r[1:] != r[:-1])
    ap = float(np.sum((r[change + 1] - r[change]) * p[change + 1]))
    return ThresholdAP(ap, float(r[-2]))


def matched_mean_distance(d, scores, gt_ids, threshold: float = 500.0) -> float:
    """Mean ``d`` over the greedy score-ordered TPs at ``threshold`` (MPJPE@500 / MDE); ``inf`` if none."""
    d, scores, gt_ids = _as_records(d, scores, gt_ids)
    tp = greedy_true_positives(d, scores, gt_ids, threshold)
    return float(np.mean(d[tp])) if np.any(tp) else math.inf


def distinct_recall(d, gt_ids, num_gt: int, threshold: float = 500.0) -> float:
    """Distinct GT ids reached by some record with ``d < threshold``, divided by ``num_gt`` (no score order)."""
    d = np.asarray(d, dtype=np.float64).reshape(-1)
    gt_ids = np.asarray(gt_ids).reshape(-1)
    if num_gt <= 0:
        return math.nan
    return len(np.unique(gt_ids[d < threshold])) / num_gt


def summarize_records(d, scores, gt_ids, num_gt: int, config: DetectionEvalConfig = DetectionEvalConfig()
                      ) -> DetectionSummary:
    """AP and recall at every threshold, mAP (mean of the APs), Recall@500 and mean TP distance @500."""
    aps, recalls = {}, {}
    for t in config.thresholds_mm:
        aps[t], recalls[t] = average_precision(d, scores, gt_ids, num_gt, t, config.eps)
    map_ = float(np.mean(list(aps.values()))) if aps else math.nan
    rec500 = distinct_recall(d, gt_ids, num_gt, config.recall_threshold_mm)
    mean_d = matched_mean_distance(d, scores, gt_ids, config.recall_threshold_mm) if num_gt > 0 else math.nan
    return DetectionSummary(aps, recalls, map_, rec500, mean_d)


def pose_distance_matrix(pred_poses: np.ndarray, gt_poses: np.ndarray, gt_visible: np.ndarray) -> np.ndarray:
    """(K, P) MPJPE in mm between predictions (K, J, 3) and GT (P, J, 3) over each GT's visible joints.

    ``gt_visible`` is (P, J) bool; a GT with no visible joint is at distance ``inf``
    from every prediction. Invisible GT joints may hold NaN.
    """
    err = np.linalg.norm(pred_poses[:, None] - np.where(gt_visible[..., None], gt_poses, 0.0)[None], axis=-1)
    count = gt_visible.sum(-1)  # (P,)
    total = np.where(gt_visible[None], err, 0.0).sum(-1)  # (K, P)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(count[None] > 0, total / np.maximum(count[None], 1), np.inf)


# ----------------------------------------------------------------------------- accumulation
class DetectionRecords:
    """Pool of (d, score, global GT id) records built frame by frame; shared by pose and root metrics."""

    def __init__(self) -> None:
        self._d: list[np.ndarray] = []
        self._score: list[np.ndarray] = []
        self._gt_id: list[np.ndarray] = []
        self.num_gt = 0

    def add(self, dist: np.ndarray, scores: np.ndarray) -> None:
        """Add one frame: ``dist`` (K, P) distances of its valid predictions to its P GT, ``scores`` (K,).

        A frame with P = 0 is skipped entirely. Predictions whose row is all ``inf``
        (no reachable GT) give no record.
        """
        num_pred, num_gt = dist.shape
        if num_gt == 0:
            return
        if num_pred:
            nearest = np.argmin(dist, axis=1)  # first minimum on ties
            d = dist[np.arange(num_pred), nearest]
            keep = np.isfinite(d)
            self._d.append(d[keep])
            self._score.append(np.asarray(scores, dtype=np.float64)[keep])
            self._gt_id.append(self.num_gt + nearest[keep])
        self.num_gt += num_gt

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R,) distances, scores and global GT ids in the order they were added."""
        if not self._d:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
        return np.concatenate(self._d), np.concatenate(self._score), np.concatenate(self._gt_id)

    def summarize(self, config: DetectionEvalConfig) -> DetectionSummary:
        return summarize_records(*self.arrays(), self.num_gt, config)


def json_float(x: float) -> float | None:
    """``x`` as a float, or ``None`` when it is NaN or infinite (JSON has neither)."""
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class PoseEvalResult:
    """Pose-level protocol results. AP and recall are fractions in [0, 1]; ``mpjpe`` in mm.

    Attributes:
        ap: threshold (mm) -> AP.
        recall: threshold (mm) -> final recall of the AP routine ("Recall@t").
        map: mean of ``ap`` over the thresholds (25..150 by default).
        recall500: Recall@500 (distinct GT reached within 500 mm / N_gt).
        mpjpe: MPJPE@500, mean over greedy TPs at 500 mm (``inf`` if none).
        num_gt: N_gt, GT persons over all frames with GT.
        num_pred: number of records (valid predictions in frames with GT).
    """

    ap: dict[float, float]
    recall: dict[float, float]
    map: float
    recall500: float
    mpjpe: float
    num_gt: int
    num_pred: int

    @property
    def mean_recall(self) -> float:
        """"MRecall" of the release: mean of ``recall`` over the thresholds."""
        return float(np.mean(list(self.recall.values()))) if self.recall else math.nan

    def to_json_dict(self) -> dict:
        """Plain JSON-safe dict (threshold keys as strings, non-finite numbers as ``None``)."""
        return {"ap": {str(k): json_float(v) for k, v in self.ap.items()},
                "recall": {str(k): json_float(v) for k, v in self.recall.items()},
                "map": json_float(self.map), "mean_recall": json_float(self.mean_recall),
                "recall500": json_float(self.recall500), "mpjpe": json_float(self.mpjpe),
                "num_gt": self.num_gt, "num_pred": self.num_pred}


def valid_prediction_mask(scores: np.ndarray, pred_valid, threshold: float, dims: dict) -> np.ndarray:
    """(K,) bool: ``scores > threshold`` and the optional (K,) ``pred_valid`` flags (shape-checked in ``dims``)."""
    valid = scores > threshold
    if pred_valid is not None:
        pred_valid = np.asarray(pred_valid, dtype=bool)
        check_shape(pred_valid, "K", dims, "pred_valid")
        valid &= pred_valid
    return valid


MIN_PERSON_EXTENT_MM = 100.0  # ours: a person's visible joints span more than this; less means metres


def _warn_if_not_mm(gt: np.ndarray, vis: np.ndarray) -> None:
    """Warn when every GT person of the frame whose visible joints span anything spans under
    :data:`MIN_PERSON_EXTENT_MM` (poses in metres?); one message text, so it shows once."""
    spans = [float(np.ptp(g[v], axis=0).max()) for g, v in zip(gt, vis) if v.sum() >= 2]
    spans = [x for x in spans if x > 0]  # a degenerate (all-equal) pose says nothing about units
    if spans and max(spans) < MIN_PERSON_EXTENT_MM:
        warnings.warn(f"every ground-truth person of a frame spans under {MIN_PERSON_EXTENT_MM:g}: are the "
                      "ground-truth poses in metres? The metrics expect millimetres", stacklevel=3)


class PoseEvaluator:
    """Accumulates frames and computes :class:`PoseEvalResult` (VoxelPose / DisPOSE protocol).

    >>> ev = PoseEvaluator()
    >>> gt = np.zeros((1, 15, 3))
    >>> ev.add_frame(gt + 10.0, [0.9], gt, np.ones((1, 15), bool))
    >>> r = ev.result()
    >>> round(r.ap[25], 4), round(r.mpjpe, 2), r.num_gt
    (1.0, 17.32, 1)
    """

    def __init__(self, config: DetectionEvalConfig = DetectionEvalConfig()) -> None:
        self.config = config
        self._records = DetectionRecords()

    def add_frame(self, pred_poses, pred_scores, gt_poses, gt_visible=None, pred_valid=None) -> None:
        """Add one frame.

        Args:
            pred_poses: (K, J, 3) predicted poses, mm.
            pred_scores: (K,) confidences; only ``score > config.score_threshold`` are evaluated.
            gt_poses: (P, J, 3) GT poses, mm (P may be 0: the frame is then skipped).
            gt_visible: (P, J) bool or float (> 0 = visible); default all visible.
            pred_valid: optional (K,) bool validity flags, ANDed with the score test.
        """
        dims: dict[str, int] = {}
        pred = np.asarray(pred_poses, dtype=np.float64)
        scores = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
        gt = np.asarray(gt_poses, dtype=np.float64)
        if gt.size == 0:  # a frame without GT is skipped entirely, its predictions never count
            return
        if pred.size == 0:
            pred = pred.reshape(0, *gt.shape[1:])
        check_shape(pred, "K J 3", dims, "pred_poses")
        check_shape(scores, "K", dims, "pred_scores")
        check_shape(gt, "P J 3", dims, "gt_poses")
        vis = np.ones(gt.shape[:2], bool) if gt_visible is None else np.asarray(gt_visible, dtype=np.float64) > 0
        check_shape(vis, "P J", dims, "gt_visible")
        valid = valid_prediction_mask(scores, pred_valid, self.config.score_threshold, dims)
        pred, scores = pred[valid], scores[valid]
        if not np.all(np.isfinite(pred)):
            raise DisposeInputError("a valid prediction has NaN or inf coordinates", field="pred_poses",
                                    fix="give invalid candidates score <= score_threshold or pred_valid=False")
        if not np.all(np.isfinite(gt[vis])):
            raise DisposeInputError("a visible GT joint has NaN or inf coordinates", field="gt_poses",
                                    fix="mark missing GT joints as not visible")
        _warn_if_not_mm(gt, vis)
        self._records.add(pose_distance_matrix(pred, gt, vis), scores)

    def result(self) -> PoseEvalResult:
        s = self._records.summarize(self.config)
        return PoseEvalResult(ap=s.ap, recall=s.recall, map=s.map, recall500=s.recall500, mpjpe=s.mean_distance,
                              num_gt=self._records.num_gt, num_pred=len(self._records.arrays()[0]))


def evaluate_poses(frames: Sequence[tuple], config: DetectionEvalConfig = DetectionEvalConfig()) -> PoseEvalResult:
    """Convenience: run :class:`PoseEvaluator` over ``(pred_poses, pred_scores, gt_poses, gt_visible)`` tuples."""
    ev = PoseEvaluator(config)
    for frame in frames:
        ev.add_frame(*frame)
    return ev.result()
