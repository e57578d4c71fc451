"""Root-level detection metrics: root AP@25..150, root mAP, Recall@500 and MDE (paper Tables 4, 10).

The same machinery as :mod:`dispose.evaluation.pose_metrics` (records, stable
score order, strict ``d < t``, all-point AP) run on 3D roots: the distance of a
prediction to a GT is the Euclidean distance between the predicted root and the
GT root, and each valid prediction (``score > 0``) is assigned to its nearest
valid GT root of the frame (release ``src/metrics/root_regression_metrics.py``;
SelfPose3d ``ap_root@t``, ``recall_root@500``, ``mpjpe_root@500``).

MDE = mean root distance over the greedy score-ordered one-to-one TPs at 500 mm,
the root analogue of MPJPE@500. Dimension legend: K predicted roots, P GT persons,
J joints. Units: mm.

>>> ev = RootEvaluator()
>>> ev.add_frame([[0.0, 0.0, 30.0]], [0.8], [[0.0, 0.0, 0.0]])
>>> r = ev.result()
>>> round(r.ap[25], 4), round(r.ap[50], 4), r.mde
(0.0, 1.0, 30.0)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dispose.checks import check_shape
from dispose.errors import DisposeInputError
from dispose.evaluation.pose_metrics import (DetectionEvalConfig, DetectionRecords, json_float,
                                             valid_prediction_mask)

# release: configs/model/Backbone/ResNet.yaml `root_idx: 2` (Panoptic-15 mid-hip / BodyCenter)
DEFAULT_ROOT_JOINTS: tuple[int, ...] = (2,)


def gt_roots_from_poses(gt_poses, gt_visible=None, root_joints: tuple[int, ...] = DEFAULT_ROOT_JOINTS
                        ) -> tuple[np.ndarray, np.ndarray]:
    """GT roots (P, 3) and validity (P,) from GT poses (P, J, 3) and visibility (P, J).

    The root is the mean of ``root_joints`` (one joint by default); it is valid when the
    mean visibility of those joints is > 0, as in the release (which averages the
    visibility channel together with the coordinates).
    """
    gt = np.asarray(gt_poses, dtype=np.float64)
    check_shape(gt, "P J 3", {}, "gt_poses")
    vis = np.ones(gt.shape[:2]) if gt_visible is None else np.asarray(gt_visible, dtype=np.float64)
    check_shape(vis, f"{gt.shape[0]} {gt.shape[1]}", {}, "gt_visible")
    idx = list(root_joints)
    return gt[:, idx].mean(axis=1), vis[:, idx].mean(axis=1) > 0


@dataclass(frozen=True)
class RootEvalResult:
    """Root-level results. AP and recall are fractions in [0, 1]; ``mde`` in mm.

    Attributes:
        ap: threshold (mm) -> root AP.
        recall: threshold (mm) -> final recall of the AP routine.
        map: root mAP, mean of ``ap`` over the thresholds.
        recall500: distinct GT roots reached within 500 mm / N_gt.
        mde: mean distance error over greedy TPs at 500 mm (``inf`` if none).
        num_gt: N_gt, valid GT roots over all frames with GT.
        num_pred: number of records.
    """

    ap: dict[float, float]
    recall: dict[float, float]
    map: float
    recall500: float
    mde: float
    num_gt: int
    num_pred: int

    def to_json_dict(self) -> dict:
        """Plain JSON-safe dict (threshold keys as strings, non-finite numbers as ``None``)."""
        return {"ap": {str(k): json_float(v) for k, v in self.ap.items()},
                "recall": {str(k): json_float(v) for k, v in self.recall.items()},
                "map": json_float(self.map), "recall500": json_float(self.recall500),
                "mde": json_float(self.mde), "num_gt": self.num_gt, "num_pred": self.num_pred}


class RootEvaluator:
    """Accumulates frames of predicted roots and computes :class:`RootEvalResult`."""

    def __init__(self, config: DetectionEvalConfig = DetectionEvalConfig()) -> None:
        self.config = config
        self._records = DetectionRecords()

    def add_frame(self, pred_roots, pred_scores, gt_roots, gt_valid=None, pred_valid=None) -> None:
        """Add one frame.

        Args:
            pred_roots: (K, 3) predicted roots, mm.
            pred_scores: (K,) confidences; only ``score > config.score_threshold`` are evaluated.
            gt_roots: (P, 3) GT roots, mm. Use :func:`gt_roots_from_poses` to take them from poses.
            gt_valid: optional (P,) bool; invalid GT roots are dropped (not counted in N_gt).
            pred_valid: optional (K,) bool validity flags, ANDed with the score test.
        """
        dims: dict[str, int] = {}
        gt = np.asarray(gt_roots, dtype=np.float64)
        if gt.size == 0:
            return
        check_shape(gt, "P 3", dims, "gt_roots")
        if gt_valid is not None:
            gt_valid = np.asarray(gt_valid, dtype=bool)
            check_shape(gt_valid, "P", dims, "gt_valid")
            gt = gt[gt_valid]
        pred = np.asarray(pred_roots, dtype=np.float64)
        if pred.size == 0:
            pred = pred.reshape(0, 3)
        scores = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
        check_shape(pred, "K 3", dims, "pred_roots")
        check_shape(scores, "K", dims, "pred_scores")
        valid = valid_prediction_mask(scores, pred_valid, self.config.score_threshold, dims)
        pred, scores = pred[valid], scores[valid]
        if not (np.all(np.isfinite(pred)) and np.all(np.isfinite(gt))):
            raise DisposeInputError("a valid predicted root or a valid GT root has NaN or inf coordinates",
                                    field="pred_roots/gt_roots", fix="mark such entries invalid")
        dist = np.linalg.norm(pred[:, None] - gt[None], axis=-1)  # (K, P)
        self._records.add(dist, scores)

    def result(self) -> RootEvalResult:
        s = self._records.summarize(self.config)
        return RootEvalResult(ap=s.ap, recall=s.recall, map=s.map, recall500=s.recall500, mde=s.mean_distance,
                              num_gt=self._records.num_gt, num_pred=len(self._records.arrays()[0]))


__all__ = ["DEFAULT_ROOT_JOINTS", "RootEvalResult", "RootEvaluator", "gt_roots_from_poses"]
