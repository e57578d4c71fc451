"""Stage II and full-pipeline evaluation: the experiments of docs/results.md "Stage II and the full pipeline".

Driver: ``python -m dispose.evaluation.stage2_eval <experiment> [options]`` with experiments

- ``train-shelf``: train Stage II self-supervised on SIMULATED detections of Shelf *training-frame*
  poses (Shelf GT of frames 0-299 and 601-3199, converted to Panoptic-15 by the approximate
  :func:`shelf14_to_panoptic15`, seen by the real Shelf cameras, detections from the scene
  generator's noise model). Training reads only the simulated detections and cameras; its
  pseudo-labels come from the training-free solver (:mod:`dispose.training.stage2`), no 3D label
  reaches a loss. The 3D poses only drive the detection simulator.
- ``shelf``: Shelf test frames 300..600, real BODY25 detections; PCP (both head conventions)
  and Recall@500 of the training-free solvers, ``solver+stage2`` and ``dispose``.
- ``synthetic`` / ``panoptic``: AP25..150, mAP, Recall@500, MPJPE on held-out synthetic scenes
  and on Panoptic 160906_band2 (CMU0, simulated detections).
- ``cameras``: Stage II on Panoptic 160906_band2 with other camera setups (CMU0(3..7), CMU1..4).
- ``ablation``: Stage II's decoder vs direct triangulation of the same association, and Stage II
  started from ground-truth roots with N(0, sigma) noise (sigma 0, 50, 100 mm).

This module is the evaluation layer: it reads ground truth to *score* and, where a row says so,
to build reference inputs (oracle association, ground-truth roots); no method row reads it.
It composes pipeline methods (:mod:`dispose.pipeline`), so it is an experiment driver on top of
the stack and is not imported by ``dispose.evaluation``'s ``__init__``.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from dispose.data.frames import Frame, GroundTruth
from dispose.data.skeletons import PANOPTIC15, SHELF14
from dispose.errors import DisposeInputError

# ----------------------------------------------------------------------------- Shelf-14 -> Panoptic-15


@dataclass(frozen=True)
class Shelf14ToPanopticConfig:
    """The APPROXIMATE Shelf-14 -> Panoptic-15 conversion (ours; Shelf has no neck, nose or mid-hip).

    neck = Shelf bottom-head; nose = bottom-head + ``nose_fraction`` (top-head - bottom-head);
    mid-hip = mean of the hips. The 12 limb joints are copied.
    """

    nose_fraction: float = 0.5  # ours: the nose about half-way up the Shelf head segment


def shelf14_to_panoptic15(poses14: np.ndarray, cfg: Shelf14ToPanopticConfig = Shelf14ToPanopticConfig()
                          ) -> np.ndarray:
    """(*, 14, 3) Shelf-14 poses (mm) -> (*, 15, 3) Panoptic-15 poses (approximate; see the config)."""
    poses14 = np.asarray(poses14, dtype=np.float64)
    if poses14.ndim < 2 or poses14.shape[-2:] != (SHELF14.num_joints, 3):
        raise DisposeInputError(f"Shelf poses must be (*, 14, 3), got {poses14.shape}", field="poses14",
                                fix="pass actorsGT poses in mm, SHELF14 order")
    s = {name: poses14[..., i, :] for i, name in enumerate(SHELF14.joints)}
    bottom, top = s["bottom_head"], s["top_head"]
    p15 = {"neck": bottom, "nose": bottom + cfg.nose_fraction * (top - bottom),
           "mid_hip": 0.5 * (s["l_hip"] + s["r_hip"])}
    return np.stack([p15[n] if n in p15 else s[n] for n in PANOPTIC15.joints], axis=-2)


def panoptic_gt_of_shelf(gt: GroundTruth) -> GroundTruth:
    """The frame's Shelf GT converted to (approximate) Panoptic-15, same ids, all joints visible."""
    poses = shelf14_to_panoptic15(gt.poses)
    return GroundTruth(poses=poses, visible=np.ones(poses.shape[:2], bool), ids=gt.ids, joint_set=PANOPTIC15.name)


def shelf_training_pose_frames(data_dir: str | Path, seed: int = 0, noise=None,
                               frames: Sequence[int] | None = None) -> list[Frame]:
    """Shelf TRAINING-split frames (0-299, 601-3199) with simulated detections of their converted GT poses.

    Cameras are the real Shelf calibration; detections come from the scene generator's noise model
    (:func:`dispose.data.synthetic.simulate_detections`, seeded by ``(seed, frame)``). Frames without
    an actor are dropped. The returned frames still carry the (converted) ground truth; the Stage II
    trainer strips it before anything reads the frame (:func:`dispose.training.stage2.strip_ground_truth`).
    """
    from dispose.data.shelf import load_shelf_campus, split_frames
    from dispose.data.synthetic import DetectionNoiseConfig, simulate_detections
    wanted = split_frames("shelf", "train") if frames is None else tuple(frames)
    test = set(split_frames("shelf", "test"))
    if test & set(wanted):
        raise DisposeInputError("Shelf test frames requested as training poses", field="frames",
                                fix="use frames outside 300..600")
    raw = load_shelf_campus(data_dir, "shelf", detections="none", frames=wanted)
    conv = [replace(f, gt=panoptic_gt_of_shelf(f.gt)) for f in raw if f.gt is not None and f.gt.num_people > 0]
    return simulate_detections(conv, noise if noise is not None else DetectionNoiseConfig(), seed=seed)


def train_on_shelf_poses(out_dir: str | Path, data_dir: str | Path, steps: int = 1000, seed: int = 0) -> Path:
    """Train Stage II (shipped ``fast()`` config, pseudo-labels) on :func:`shelf_training_pose_frames`."""
    from dispose.training.stage2 import train_stage2
    frames = shelf_training_pose_frames(data_dir, seed=seed)
    train_stage2(out_dir, steps=steps, seed=seed, progress=False, frames=frames)
    return Path(out_dir)
