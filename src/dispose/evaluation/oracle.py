"""ORACLE reference for evaluation only: ground-truth association + plain triangulation.

This is *not* a method: it reads the frame's 3D ground truth. It answers "how good can
any association be on these 2D detections?", so that a solver's PCP/AP can be read
against the ceiling the detections allow.

1. **Association** (:func:`oracle_association`): the GT poses are projected into every
   view; each grouped 2D detection is compared with each GT actor by the mean pixel
   distance over the joints both have (the 12 limb joints for Shelf/Campus ``shelf14``
   GT, the visible joints for Panoptic-15 GT), and detections and actors are matched
   one-to-one per view (Hungarian, :func:`scipy.optimize.linear_sum_assignment`). A
   match farther than ``max_mean_px`` is dropped (a false positive or a different
   person). The people of the association are the GT actors matched in at least one
   view, in GT order.
2. **Triangulation**: plain confidence-weighted DLT (weight = 2D score, every joint
   with a score > 0, no worst-view dropout, no anatomy filter); joints seen in fewer
   than two views are filled from the mean pose for the metrics (as every method) and
   written ``null``.

Legend: V views, N detections of a view, A GT actors, J joints. World mm, image px.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import PANOPTIC15_TO_14_LIMBS
from dispose.assignment.types import Association
from dispose.solvers.pose_triangulation import PoseTriangulationConfig


@dataclass(frozen=True)
class OracleConfig:
    """Parameters of the oracle reference."""

    # ours: a detection whose mean distance to every projected GT actor exceeds this is left unassigned
    max_mean_px: float = 50.0
    # plain confidence-weighted DLT: every joint with score > 0, no worst-view dropout
    triangulation: PoseTriangulationConfig = field(
        default_factory=lambda: PoseTriangulationConfig(confidence_threshold=0.0, max_drops=0))


def _gt_and_detection_joints(frame: Frame) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """GT poses (A, K, 3), GT visibility (A, K) and the Panoptic-15 index of each of the K compared joints."""
    gt = frame.gt
    if gt is None:
        raise DisposeInputError(f"frame {frame.index} has no ground truth; the oracle reference needs it",
                                field="--method", fix="use --method oracle only with `dispose eval` on data with GT")
    if gt.joint_set == "shelf14":
        k = len(PANOPTIC15_TO_14_LIMBS)
        return gt.poses[:, :k], np.asarray(gt.visible, bool)[:, :k], list(PANOPTIC15_TO_14_LIMBS)
    if gt.joint_set == "panoptic15":
        return gt.poses, np.asarray(gt.visible, bool), list(range(15))
    raise DisposeInputError(f"oracle: unsupported ground-truth joint set '{gt.joint_set}'", field="gt.joint_set",
                            fix="use shelf14 or panoptic15 ground truth")


def detection_gt_costs(frame: Frame) -> list[np.ndarray]:
    """Per view, the (N, A) mean pixel distance between each detection and each projected GT actor.

    Over the joints present in the detection (score > 0) and visible in the GT; ``inf`` where none.
    """
    gt, visible, p15 = _gt_and_detection_joints(frame)
    cams = frame.cameras
    uv = cams.project(torch.as_tensor(gt, dtype=cams.dtype))[0].cpu().numpy()  # (V, A, K, 2)
    costs = []
    for v, det in enumerate(frame.views):
        d = det.poses[:, p15]  # (N, K, 3)
        dist = np.linalg.norm(d[:, None, :, :2] - uv[v][None], axis=-1)  # (N, A, K)
        use = (d[:, None, :, 2] > 0) & visible[None]
        n = use.sum(-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            costs.append(np.where(n > 0, np.where(use, dist, 0.0).sum(-1) / n, np.inf))
    return costs


def oracle_association(frame: Frame, cfg: OracleConfig = OracleConfig()) -> Association:
    """(P, V) association of the P <= A GT actors matched in some view, in GT order (see the module docstring)."""
    costs = detection_gt_costs(frame)
    A, V = frame.gt.num_people, len(frame.views)
    edges = torch.full((A, V), -1, dtype=torch.long)
    for v, cost in enumerate(costs):
        if cost.size == 0:
            continue
        finite = np.where(np.isfinite(cost), cost, 1e12)
        rows, cols = linear_sum_assignment(finite)
        for i, a in zip(rows, cols):
            if cost[i, a] <= cfg.max_mean_px:
                edges[a, v] = int(i)
    keep = (edges >= 0).any(1)
    return Association(edges=edges[keep], scores=torch.ones(int(keep.sum()), dtype=torch.float64), method="oracle")
