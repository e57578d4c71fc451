"""Synthetic multi-view scenes: procedural poses, pose banks, rigs, a detector model.

See docs/synthetic.md. Typical use:

>>> from dispose.data.synthetic import SceneConfig, generate_frames
>>> frames = generate_frames(SceneConfig(num_people=(1, 3), num_views=4, seed=1), 3)
>>> [f.num_views for f in frames]
[4, 4, 4]
"""
from dispose.data.synthetic.bank import PanopticBankConfig, PoseBank
from dispose.data.synthetic.detection import DetectionNoiseConfig, synthesize_detections
from dispose.data.synthetic.placement import place_people
from dispose.data.synthetic.poses import (
    ACTIVITIES,
    BONE_RATIOS,
    ActivityRanges,
    BodyConfig,
    activity_names,
    sample_local_poses,
    sample_poses,
)
from dispose.data.synthetic.rigs import RigConfig, dome_rig, make_rig, random_rig, ring_rig, volume_center
from dispose.data.synthetic.scene import SceneConfig, generate_frames, simulate_detections

__all__ = [
    "ACTIVITIES",
    "BONE_RATIOS",
    "ActivityRanges",
    "BodyConfig",
    "activity_names",
    "sample_local_poses",
    "sample_poses",
    "place_people",
    "PoseBank",
    "PanopticBankConfig",
    "RigConfig",
    "ring_rig",
    "dome_rig",
    "random_rig",
    "make_rig",
    "volume_center",
    "DetectionNoiseConfig",
    "synthesize_detections",
    "SceneConfig",
    "generate_frames",
    "simulate_detections",
]
