"""Stage II evaluation inputs: the Shelf-14 -> Panoptic-15 pose conversion, Shelf training-pose
frames for simulation, evaluation frame sets, and ground-truth reference inputs (oracle
association edges, noisy ground-truth roots) - used only to *score* and to build reference rows.

The experiments of docs/results.md "Stage II and the full pipeline" are driven by
``python -m dispose.experiments.stage2`` (:mod:`dispose.experiments.stage2`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple, Sequence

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


# ----------------------------------------------------------------------------- data sets

EVAL_SEED = 20260  # the held-out seed of tests/bench_stage2_eval.py (training draws other seeds)
PANOPTIC_EVAL_SEQUENCE = "160906_band2"  # not in the Stage II training pose bank (160906_band1)
CAMERA_SETUPS = ("CMU0(3)", "CMU0(4)", "CMU0(5)", "CMU0(6)", "CMU0(7)", "CMU1", "CMU2", "CMU3", "CMU4")
ROOT_NOISE_MM = (0.0, 50.0, 100.0)  # paper App.: GT roots and N(0, 50 / 100 mm) perturbations
# ours: the held-out synthetic scenes: 5 views (Shelf's count), 1-4 procedural people
EVAL_VIEWS = 5
EVAL_PEOPLE = (1, 4)


def synthetic_eval_frames(num_frames: int, seed: int = EVAL_SEED) -> list[Frame]:
    """Held-out synthetic scenes: random ring/dome rig per frame, :data:`EVAL_VIEWS` views,
    :data:`EVAL_PEOPLE` procedural people."""
    from dispose.data.synthetic import SceneConfig, generate_frames
    cfg = SceneConfig(num_people=EVAL_PEOPLE, num_views=EVAL_VIEWS, rig="random", rig_per_frame=True, seed=seed)
    return generate_frames(cfg, num_frames)


def panoptic_eval_frames(data_root: Path, setup: str = "CMU0", seed: int = EVAL_SEED) -> list[Frame]:
    """Panoptic 160906_band2 (real cameras of ``setup``, real GT) with simulated detections."""
    from dispose.data.panoptic import load_panoptic
    from dispose.data.synthetic import simulate_detections
    return simulate_detections(load_panoptic(data_root / "panoptic" / PANOPTIC_EVAL_SEQUENCE, setup=setup), seed=seed)


def shelf_test_frames(data_root: Path) -> list[Frame]:
    """Shelf test frames 300..600 with the real BODY25 detections (grouped people)."""
    from dispose.data.shelf import load_shelf_campus
    return load_shelf_campus(data_root / "shelf", "shelf", "test", detections="body25")


# ----------------------------------------------------------------------------- reference inputs (use GT)

class GtSlots(NamedTuple):
    """Stage II inputs built from the ground truth (evaluation references only).

    roots: (P, 3) GT mid-hip (+ noise) mm; edges: (P, V) detection of GT person p per view (-1 none);
    scores: (P,) ones.
    """

    roots: np.ndarray
    edges: np.ndarray
    scores: np.ndarray


def gt_identity_edges(frame: Frame) -> np.ndarray:
    """(P, V) edges from the simulator's detection identities (``person_ids``; evaluation only)."""
    P = frame.gt.num_people
    edges = np.full((P, frame.num_views), -1, dtype=np.int64)
    for v, det in enumerate(frame.views):
        if det.person_ids is None:
            raise DisposeInputError(f"frame {frame.index}, view {v}: no detection identities", field="person_ids",
                                    fix="use frames with simulated detections")
        for n, pid in enumerate(det.person_ids):
            if pid >= 0:
                edges[pid, v] = n
    return edges


def gt_root_slots(frame: Frame, sigma_mm: float, rng: np.random.Generator, with_edges: bool = True) -> GtSlots:
    """GT roots (Panoptic-15 mid-hip) + N(0, sigma) per coordinate, with the GT association as edges."""
    gt = frame.gt
    roots = gt.poses[:, PANOPTIC15.root] + rng.normal(0.0, sigma_mm, size=(gt.num_people, 3))
    roots = np.where(gt.visible[:, PANOPTIC15.root, None], roots, np.nan)
    edges = gt_identity_edges(frame) if with_edges else np.full((gt.num_people, frame.num_views), -1)
    return GtSlots(roots, edges, np.ones(gt.num_people))
