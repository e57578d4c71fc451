"""Detection anchors of the Stage II decoder (``anchor_mode="detections"``, ours).

Dimension legend: V views, N_v detections of view v, P person slots, J = 15 joints.
Pixels of the (possibly augmented) images; scores in [0, 1], 0 = missing.

In keypoint mode Stage II knows, for every person slot, which 2D detection of each view
was associated with it (Stage I or a training-free association: ``edges (P, V)``, -1 =
none). That detection's joint is the node's *anchor* ``a_vpj``:

- the offset head is residual on it: ``refined = uv + (a - uv) + correction`` for anchored
  nodes (the correction is ``tanh(.) * correction_scale * box_vp`` with ``box_vp`` the 2D size of
  the anchor detection, ~0 at initialisation), ``uv + tanh(.) * offset_scale * max(W, H)``
  (the heatmap path of the release) for nodes without an anchor;
- the triangulation logit gets a fixed prior ``log s`` (anchored, ``s >= min_score``),
  ``log s + low_score_logit`` (anchored, ``s < min_score``) or ``missing_logit`` (no anchor),
  so that at initialisation (learned logit ~ constant) the first layer is the score-weighted
  DLT of the associated detections, the same problem as
  :func:`dispose.solvers.pose_triangulation.triangulate_people` without its dropout;
- every node sees ``[clip((a - uv) / box), |(a - uv) / box|, s, anchored, s < min_score]``
  through :class:`AnchorEmbedding`, i.e. from layer 2 on its view's reprojection residual,
  so the network can learn robust per-view weights (down-weight outlier views and joints).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import nn

from dispose.checks import check_shape
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError

ANCHOR_MODES = ("detections", "none")
# ours: at inference, an associated detection's joint this far (px) from the input pose's projection is no
# anchor (Stage2Refiner): a gross error, 4x the input triangulation's worst-view dropout threshold of 16 px
# (release; PoseTriangulationConfig.dropout_threshold_px); 32 px (the pipeline's view_outlier_px) cost Shelf
# 0.15 PCP (docs/results.md, "One wrong keypoint")
OUTLIER_ANCHOR_PX = 64.0
NUM_ANCHOR_FEATURES = 6  # delta (2), |delta|, score, anchored, low score


@dataclass(frozen=True)
class AnchorConfig:
    """Detection anchors (all ours; ``anchor_mode="none"`` is the release's prior-only decoder).

    The switch itself is :attr:`DecoderConfig.anchor_mode` (``detections`` | ``none``).

    Attributes:
        min_score: anchors below this score get ``low_score_logit`` (release DLT threshold 0.3).
        low_score_logit: prior logit added to low-score anchors (e^-6: ~excluded at init).
        missing_logit: prior logit of nodes without an anchor (e^-8 relative weight at init).
        correction_scale: anchored offsets are ``tanh(.) * correction_scale * box`` px.
        delta_clip: the normalised anchor residual fed to the network is clipped to +-this.
        min_box_frac: smallest person box, as a fraction of max(W, H) (guards 1-joint detections).
    """

    min_score: float = 0.3  # release: triangulation confidence threshold
    low_score_logit: float = -6.0  # ours (the anchored mode is ours: the release samples heatmaps)
    missing_logit: float = -8.0  # ours
    correction_scale: float = 0.1  # ours
    delta_clip: float = 4.0  # ours
    min_box_frac: float = 0.02  # ours


def gather_anchors(view_poses: Sequence[np.ndarray], edges: np.ndarray,
                   num_joints: int = PANOPTIC15.num_joints) -> torch.Tensor:
    """(V, P, J, 3) float64 anchors: the associated detection of each person slot in each view.

    Args:
        view_poses: V arrays (N_v, J, 3) px + score (e.g. ``ViewDetections.poses``).
        edges: (P, V) detection index per view, -1 = none.

    Returns:
        Zeros (score 0) where a slot has no detection in a view.
    """
    edges = np.asarray(edges, dtype=np.int64)
    V = len(view_poses)
    if edges.ndim != 2 or edges.shape[1] != V:
        raise DisposeInputError(f"edges must be (P, {V}), got {edges.shape}", field="edges",
                                fix="pass the association of the same views (P, V), -1 = no detection")
    out = np.zeros((V, edges.shape[0], num_joints, 3))
    for v, poses in enumerate(view_poses):
        poses = np.asarray(poses, dtype=np.float64)
        has = edges[:, v] >= 0
        if not has.any():
            continue
        if edges[has, v].max() >= len(poses):
            raise DisposeInputError(f"edges refer to detection {edges[has, v].max()} of view {v}, which has "
                                    f"{len(poses)}", field="edges", fix="pass the views the association was solved on")
        out[v, has] = poses[edges[has, v]]
    return torch.from_numpy(np.nan_to_num(out))


def anchor_box_size(anchors: torch.Tensor, image_size: torch.Tensor, min_frac: float) -> torch.Tensor:
    """(V, P) larger side (px) of each anchor detection's box, at least ``min_frac * max(W, H)``."""
    check_shape(anchors, "V P J 3", {"V": int(image_size.shape[0])}, "anchors")
    has = anchors[..., 2] > 0
    big = torch.finfo(anchors.dtype).max
    lo = torch.where(has[..., None], anchors[..., :2], torch.full_like(anchors[..., :2], big)).amin(2)
    hi = torch.where(has[..., None], anchors[..., :2], torch.full_like(anchors[..., :2], -big)).amax(2)
    side = torch.where(has.any(-1), (hi - lo).amax(-1), torch.zeros_like(lo[..., 0]))
    floor = min_frac * image_size.to(anchors.dtype).amax(-1)[:, None]
    return torch.maximum(side, floor)


def anchor_prior_logit(score: torch.Tensor, cfg: AnchorConfig) -> torch.Tensor:
    """Fixed logit prior of each node from its anchor score (see the module docstring)."""
    low = torch.where(score < cfg.min_score, cfg.low_score_logit, 0.0).to(score.dtype)
    logs = torch.log(score.clamp(min=torch.finfo(score.dtype).tiny)) + low
    return torch.where(score > 0, logs, torch.full_like(score, cfg.missing_logit))


def anchor_features(anchors: torch.Tensor, uv: torch.Tensor, box: torch.Tensor, cfg: AnchorConfig) -> torch.Tensor:
    """(V, P, J, 6) network input of the anchors relative to the current projections ``uv`` (V, P, J, 2)."""
    s = anchors[..., 2]
    has = (s > 0).to(uv.dtype)
    delta = (anchors[..., :2] - uv) / box[..., None, None] * has[..., None]
    delta = delta.clamp(-cfg.delta_clip, cfg.delta_clip)
    low = ((s > 0) & (s < cfg.min_score)).to(uv.dtype)
    return torch.cat([delta, delta.norm(dim=-1, keepdim=True), s[..., None], has[..., None], low[..., None]], -1)


class AnchorEmbedding(nn.Module):
    """MLP(6 -> d, LN, GELU, d) of :func:`anchor_features`."""

    def __init__(self, d_model: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(NUM_ANCHOR_FEATURES, d_model), nn.LayerNorm(d_model), nn.GELU(),
                                 nn.Linear(d_model, d_model))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats)
