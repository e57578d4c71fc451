"""Synthetic multi-view frames, and simulated detections for real frames.

:func:`generate_frames` draws, for each frame independently (no motion between
frames), a number of people in ``cfg.num_people``, their poses (procedural, from a
:class:`~dispose.data.synthetic.bank.PoseBank`, or a mix), places them in the
``area_mm`` rectangle with roots at least ``min_root_distance_mm`` apart, and
detects them in a rig with :func:`~dispose.data.synthetic.detection.synthesize_detections`.

Randomness: frame ``i`` uses generators seeded by ``(cfg.seed, i, stream)`` with
separate streams for the rig, the poses and the detections. So the first k frames
of a longer run are the same k frames, and changing the noise config leaves the
poses and rigs unchanged.

>>> frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3), 2)
>>> len(frames), frames[0].gt.poses.shape, frames[0].num_views
(2, (2, 15, 3), 3)
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from dispose.checks import check_choice
from dispose.data.frames import Frame, GroundTruth
from dispose.data.synthetic.bank import PoseBank
from dispose.data.synthetic.detection import DetectionNoiseConfig, synthesize_detections
from dispose.data.synthetic.placement import place_people
from dispose.data.synthetic.poses import ACTIVITIES, BodyConfig, sample_local_poses
from dispose.data.synthetic.rigs import RigConfig, make_rig, volume_center
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

RIGS = ("ring", "dome", "random", "real")
POSE_SOURCES = ("procedural", "bank", "mixed")
# Stream numbers of the per-frame generators.
RIG_STREAM, POSE_STREAM, DETECTION_STREAM = 0, 1, 2


@dataclass(frozen=True)
class SceneConfig:
    """What :func:`generate_frames` draws.

    Attributes:
        num_people: (min, max) people per frame, inclusive (K).
        num_views: cameras per synthetic rig (V); ignored for ``rig="real"``.
        rig: ``ring``, ``dome``, ``random`` (either, per rig) or ``real`` (the given cameras).
        rig_per_frame: draw a new synthetic rig for every frame (else one for all frames).
        pose_source: ``procedural``, ``bank`` or ``mixed`` (each person from the bank
            with probability ``bank_fraction``).
        bank_fraction: see ``pose_source``.
        activities: activities of procedural people (see ``poses.ACTIVITIES``).
        activity_weights: their relative frequencies (empty = uniform).
        area_mm: (width x, depth y) of the floor rectangle holding the roots.
        area_center_mm: (x, y) of its centre; empty = the rig's target for synthetic
            rigs, the point the cameras look at (on the floor) for real ones.
        min_root_distance_mm: horizontal distance kept between any two roots.
        noise: the detector model.
        rig_config: the synthetic rig distributions.
        body: procedural body sizes.
        seed: the master seed.
    """

    num_people: tuple[int, int] = (1, 4)
    num_views: int = 5
    rig: str = "ring"
    rig_per_frame: bool = False
    pose_source: str = "procedural"
    bank_fraction: float = 0.5
    activities: tuple[str, ...] = tuple(ACTIVITIES)
    activity_weights: tuple[float, ...] = ()
    area_mm: tuple[float, float] = (4000.0, 4000.0)
    area_center_mm: tuple[float, ...] = ()
    min_root_distance_mm: float = 600.0
    noise: DetectionNoiseConfig = field(default_factory=DetectionNoiseConfig)
    rig_config: RigConfig = field(default_factory=RigConfig)
    body: BodyConfig = field(default_factory=BodyConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.num_people
        if not 0 <= lo <= hi:
            raise DisposeInputError(f"num_people must be (min, max) with 0 <= min <= max, got {self.num_people}",
                                    field="num_people", fix="e.g. num_people=(1, 4)")
        check_choice(self.rig, RIGS, "rig")
        check_choice(self.pose_source, POSE_SOURCES, "pose_source", "pose source")
        unknown = sorted(set(self.activities) - set(ACTIVITIES))
        if unknown or not self.activities:
            raise DisposeInputError(f"unknown or no activities {unknown}", field="activities",
                                    fix=f"use some of {list(ACTIVITIES)}")
        if self.activity_weights and (len(self.activity_weights) != len(self.activities)
                                      or min(self.activity_weights) < 0 or sum(self.activity_weights) <= 0):
            raise DisposeInputError("activity_weights must be one non-negative weight per activity",
                                    field="activity_weights", fix="give as many weights as activities, or none")
        if self.rig != "real" and self.num_views < 1:
            raise DisposeInputError(f"num_views must be >= 1, got {self.num_views}", field="num_views",
                                    fix="use at least one camera")
        if self.area_center_mm and len(self.area_center_mm) != 2:
            raise DisposeInputError("area_center_mm must be (x, y) or empty", field="area_center_mm",
                                    fix="give two numbers, or () for automatic")


def _frame_rng(seed: int, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), stream]))


def _local_poses(rng: np.random.Generator, n: int, cfg: SceneConfig,
                 bank: PoseBank | None) -> tuple[np.ndarray, list[str]]:
    """(n, 15, 3) root-centred poses and each person's activity (``bank`` for bank poses)."""
    if cfg.pose_source == "procedural":
        from_bank = np.zeros(n, dtype=bool)
    elif cfg.pose_source == "bank":
        from_bank = np.ones(n, dtype=bool)
    else:
        from_bank = rng.random(n) < cfg.bank_fraction
    w = np.asarray(cfg.activity_weights or [1.0] * len(cfg.activities), dtype=np.float64)
    acts = [cfg.activities[i] for i in rng.choice(len(cfg.activities), size=n, p=w / w.sum())]
    acts = ["bank" if b else a for a, b in zip(acts, from_bank)]
    poses = np.zeros((n, 15, 3))
    proc = np.flatnonzero(~from_bank)
    poses[proc] = sample_local_poses(rng, proc.size, [acts[i] for i in proc], cfg.body)
    if from_bank.any():
        poses[from_bank] = bank.sample_local(rng, int(from_bank.sum()))
    return poses, acts


def _area_center(cfg: SceneConfig, cameras: Cameras) -> tuple[float, float]:
    if cfg.area_center_mm:
        return float(cfg.area_center_mm[0]), float(cfg.area_center_mm[1])
    if cfg.rig == "real":
        c = volume_center(cameras)
        return float(c[0]), float(c[1])
    return float(cfg.rig_config.target_mm[0]), float(cfg.rig_config.target_mm[1])


def generate_frames(cfg: SceneConfig, num_frames: int, cameras: Cameras | None = None,
                    bank: PoseBank | None = None, first_frame: int = 0) -> list[Frame]:
    """``num_frames`` synthetic frames with ground truth and simulated detections.

    Args:
        cfg: what to draw.
        num_frames: how many frames.
        first_frame: index of the first frame; frame ``i`` depends only on ``cfg`` and ``i``, so
            frames ``a..b`` equal those of a run from 0.
        cameras: the rig for ``cfg.rig == "real"`` (required then, refused otherwise).
        bank: the pose bank for ``pose_source`` ``bank``/``mixed``.

    Returns:
        Frames with ``gt = GroundTruth(poses (P, 15, 3) mm, visible (P, 15), ids = 0..P-1,
        "panoptic15")``, one :class:`ViewDetections` per camera, and ``meta`` with
        ``synthetic=True``, ``seed``, ``rig`` and ``activities`` (one per person).
    """
    if cfg.rig == "real" and cameras is None:
        raise DisposeInputError("rig='real' needs the cameras", field="cameras", fix="pass cameras=<Cameras>")
    if cfg.rig != "real" and cameras is not None:
        raise DisposeInputError(f"cameras given but rig='{cfg.rig}'", field="rig",
                                fix="set rig='real' to use the given cameras, or pass no cameras")
    if cfg.pose_source != "procedural" and bank is None:
        raise DisposeInputError(f"pose_source='{cfg.pose_source}' needs a pose bank", field="bank",
                                fix="pass bank=PoseBank(...) or use pose_source='procedural'")
    frames: list[Frame] = []
    rig = cameras
    center = _area_center(cfg, rig) if rig is not None else None
    if first_frame < 0:
        raise DisposeInputError(f"first_frame must be >= 0, got {first_frame}", field="first_frame",
                                fix="frame indices start at 0")
    for i in range(int(first_frame), int(first_frame) + int(num_frames)):
        if cfg.rig != "real" and (rig is None or cfg.rig_per_frame):
            rig = make_rig(cfg.rig, _frame_rng(cfg.seed, i if cfg.rig_per_frame else 0, RIG_STREAM),
                           cfg.num_views, cfg.rig_config)
            center = _area_center(cfg, rig)
        rng = _frame_rng(cfg.seed, i, POSE_STREAM)
        n = int(rng.integers(cfg.num_people[0], cfg.num_people[1] + 1))
        local, acts = _local_poses(rng, n, cfg, bank)
        poses = place_people(rng, local, area_mm=cfg.area_mm, center_mm=center,
                             min_root_distance_mm=cfg.min_root_distance_mm)
        visible = np.ones((n, 15), dtype=bool)
        views = synthesize_detections(rig, poses, visible, cfg.noise, _frame_rng(cfg.seed, i, DETECTION_STREAM))
        gt = GroundTruth(poses=poses, visible=visible, ids=np.arange(n, dtype=np.int64), joint_set="panoptic15")
        meta = {"synthetic": True, "seed": cfg.seed, "rig": cfg.rig, "activities": tuple(acts)}
        frames.append(Frame(index=i, cameras=rig, views=views, gt=gt, meta=meta))
    return frames


def simulate_detections(frames: Sequence[Frame], noise_cfg: DetectionNoiseConfig = DetectionNoiseConfig(),
                        seed: int = 0) -> list[Frame]:
    """Real frames (real cameras, real Panoptic-15 ground truth) with simulated detections.

    The views of each frame are replaced by :func:`synthesize_detections` of its
    ground truth (visible joints only), drawn from a generator seeded by
    ``(seed, frame.index)``; ``meta["simulated_detections"] = seed``.
    """
    out = []
    for frame in frames:
        gt = frame.gt
        if gt is None or gt.joint_set != "panoptic15":
            raise DisposeInputError(f"frame {frame.index} has no Panoptic-15 ground truth to detect", field="gt",
                                    fix="simulate detections only on frames with panoptic15 ground truth")
        rng = _frame_rng(seed, frame.index, DETECTION_STREAM)
        views = synthesize_detections(frame.cameras, gt.poses, gt.visible, noise_cfg, rng)
        out.append(replace(frame, views=views, meta={**frame.meta, "simulated_detections": int(seed)}))
    return out
