"""Layer 3, Stage II: pose regression from roots by hypergraph refinement (paper Sec. 3.2-3.3).

- :mod:`~dispose.regression.prior`: the yaw-averaged mean pose placed at each root;
- :mod:`~dispose.regression.encoder`: per-view feature encoders (keypoint-heatmap CNN);
- :mod:`~dispose.regression.hypergraphs`: incidence lists of the two hypergraphs;
- :mod:`~dispose.regression.anchors`: detection anchors (``anchor_mode="detections"``, keypoint mode);
- :mod:`~dispose.regression.decoder`: :class:`HypergraphPoseDecoder`;
- :mod:`~dispose.regression.model`: :class:`Stage2Model` (encoder + decoder), loading checkpoints;
- :mod:`~dispose.regression.refiner`: :class:`Stage2Refiner`, Stage II on any association's output;
- :mod:`~dispose.regression.losses`: the Stage II loss terms;
- :mod:`~dispose.regression.augment`: affine view augmentation folded into the cameras.

See docs/stage2.md.
"""
from dispose.regression.anchors import AnchorConfig, gather_anchors
from dispose.regression.augment import (AugmentConfig, augment_cameras, augment_keypoints, sample_affine,
                                        sample_slot_affines, transform_points, warp_maps)
from dispose.regression.decoder import DecoderConfig, HypergraphPoseDecoder, LayerOutput
from dispose.regression.encoder import FeatureEncoder, FeatureMaps, KeypointEncoderConfig, KeypointHeatmapEncoder
from dispose.regression.hypergraphs import Incidence, multiview_incidence, person_part_incidence
from dispose.regression.losses import LossConfig, Stage2Losses, Stage2Targets, stack_slots, stage2_losses
from dispose.regression.prior import MEAN_POSE_P15_MM, place_prior, yaw_averaged_mean_pose

__all__ = [
    "AnchorConfig", "gather_anchors",
    "AugmentConfig", "augment_cameras", "augment_keypoints", "sample_affine", "sample_slot_affines",
    "transform_points", "warp_maps",
    "DecoderConfig", "HypergraphPoseDecoder", "LayerOutput",
    "FeatureEncoder", "FeatureMaps", "KeypointEncoderConfig", "KeypointHeatmapEncoder",
    "Incidence", "multiview_incidence", "person_part_incidence",
    "LossConfig", "Stage2Losses", "Stage2Targets", "stack_slots", "stage2_losses",
    "MEAN_POSE_P15_MM", "place_prior", "yaw_averaged_mean_pose",
]
