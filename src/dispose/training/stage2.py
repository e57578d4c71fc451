"""Stage II training from 2D pseudo-labels only (paper Sec. 3.3, App. A; release facts Sec. 6.1, 7, 11).

Dimension legend: A augmentation slots (slot 0 = identity), V views, M detections per
view (padded), P person slots (aligned with the pseudo persons), J = 15 joints.
World mm; image pixels of each slot's (augmented) view.

Data, per training sample (:class:`PseudoLabelSource`):

1. a synthetic frame: a random rig of ``views`` cameras, procedural people and people from
   the Panoptic ground-truth pose bank, detections from the scene generator's noise model;
   or (``data.recording``) a frame of a user's own recording (:mod:`dispose.data.recording`:
   its calibration and real detections, no ground truth);
2. its ground truth is removed at once (:func:`strip_ground_truth`: ``gt=None`` and no
   detection identities), so nothing below can read it;
3. pseudo-labels from a training-free solver (:func:`dispose.solvers.pseudo_labels.label_frame`
   with COMPOSE when available, else MvPose): curated 2D pseudo-poses and a pseudo-3D pose per
   accepted person (anatomical filter, >= ``min_person_joints`` joints, release: 12);
4. anchors (``anchor_mode="detections"``, ours): the raw detection the pseudo-label association
   gave each slot in each view, as the refiner gets them from an association at inference;
5. roots: the release teacher-forces the pseudo persons' own roots (pseudo-3D mid-hip) with
   N(0, 64 mm) jitter per coordinate, slot p = pseudo person p (``root_source="pseudo"``);
   ``root_source="stage1"`` (the paper's coupling) takes a Stage I root callable instead and
   matches its roots to the pseudo persons (Hungarian, < ``stage1_match_mm``);
6. A = 3 augmentation slots: per view a random pixel affine (slot 0 identity) folded into the
   cameras (``K' = A K``), applied to the input detections, the anchors and the pseudo-2D targets.

Loss (:func:`stage2_loss`): :func:`dispose.regression.losses.stage2_losses` over all slots and
layers (coord, heatmap, anchor to the pseudo-3D, cross-affine, residual; release weights).
Optimisation, checkpoints, logs and curves: :func:`dispose.training.loop.train`.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from dispose.checks import check_choice
from dispose.data.frames import Frame
from dispose.data.paths import default_data_root
from dispose.data.recording import RecordingConfig
from dispose.data.skeletons import PANOPTIC15
from dispose.data.synthetic import DetectionNoiseConfig, PoseBank, SceneConfig, generate_frames
from dispose.data.synthetic.bank import PANOPTIC_GT_GLOB
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.regression.anchors import gather_anchors
from dispose.regression.augment import AugmentConfig, augment_cameras, augment_keypoints, sample_slot_affines
from dispose.regression.losses import LossConfig, Stage2Targets, stack_slots, stage2_losses
from dispose.regression.model import (Stage2Config, Stage2Model, load_stage2, roots_from_poses,
                                      stack_detections)
from dispose.solvers import registry
from dispose.solvers.pseudo_labels import PseudoLabelConfig, PseudoLabelFrame, label_frame
from dispose.training.checkpoint import load_model_weights
from dispose.training.distributed import Shard, rank_rng
from dispose.training.loop import TrainConfig, TrainSummary, exporting_weights, run_folder_lock, train
from dispose.training.recorded_labels import (load_labelled_recording, read_recording_labels, stored_labels,
                                              warn_other_settings, warn_other_solver)
from dispose.training.schedule import OptimConfig
from dispose.training.seeding import seed_everything

ROOT_SOURCES = ("pseudo", "stage1")
SOLVERS = ("auto", "compose", "mvpose")
EXPORTED_WEIGHTS = "model.safetensors"
RootsFn = Callable[[Frame], np.ndarray]


@dataclass(frozen=True)
class Stage2DataConfig:
    """Training frames (synthetic scenes or a recording) and pseudo-label selection.

    Attributes:
        views: (min, max) cameras per random rig, inclusive.
        num_people: (min, max) people per frame.
        rig: ``random`` (ring or dome per frame), ``ring`` or ``dome``.
        pose_source: ``procedural``, ``bank`` or ``mixed`` (see :class:`SceneConfig`).
        bank_fraction: share of bank people for ``mixed``.
        bank_sequences: Panoptic sequences whose ground-truth poses form the bank (only their
            3D poses drive the simulator; no 3D reaches the losses).
        data_root: data folder holding ``panoptic/``; "" = :func:`default_data_root`.
        area_mm: floor rectangle of the roots.
        solver: pseudo-label association: ``auto`` (COMPOSE if available, else MvPose).
        min_person_joints: pseudo persons need this many confident 3D joints (release: 12).
        max_resamples: frames drawn per sample until one has a usable pseudo person.
        recording: train on this recording's frames instead of synthetic scenes (empty = synthetic).
    """

    views: tuple[int, int] = (3, 8)
    num_people: tuple[int, int] = (1, 5)
    rig: str = "random"
    pose_source: str = "mixed"
    bank_fraction: float = 0.5
    bank_sequences: tuple[str, ...] = ("160906_band1",)
    data_root: str = ""
    area_mm: tuple[float, float] = (4000.0, 4000.0)
    solver: str = "auto"
    min_person_joints: int = 12  # release: PseudoGTDataLoader min_visible_joints
    max_resamples: int = 20
    recording: RecordingConfig = field(default_factory=RecordingConfig)  # ours

    def __post_init__(self) -> None:
        if not 2 <= self.views[0] <= self.views[1]:
            raise DisposeInputError(f"views must be (min, max) with 2 <= min <= max, got {self.views}",
                                    field="data.views", fix="e.g. (3, 8)")
        check_choice(self.solver, SOLVERS, "data.solver", "solver")


def _default_train() -> TrainConfig:
    # ours: a CPU-sized run of the shipped checkpoint (release: 25k steps, batch 2 x 2 GPUs, lr 3e-4,
    # warmup 1000); a tiny model and a short run take a larger rate and a short warmup
    optim = OptimConfig(lr=1e-3, warmup_steps=50)
    return TrainConfig(max_steps=1000, batch_size=1, log_every=10, ckpt_every=100, keep_last=2, eval_every=0,
                       optim=optim)


@dataclass(frozen=True)
class Stage2TrainConfig:
    """Everything a Stage II training run uses (saved with every checkpoint).

    Attributes:
        root_source: ``pseudo`` (release: teacher-forced pseudo roots + jitter) or ``stage1``
            (paper: roots from Stage I, needs a ``stage1_roots`` callable).
        root_jitter_mm: std of the per-coordinate root jitter (release: PSEUDO_REF_JITTER_MM = 64).
        stage1_match_mm: Stage I roots farther than this from every pseudo person are unused.
        threads: torch CPU threads.
        stage1_checkpoint: the Stage I checkpoint whose roots ``root_source="stage1"`` uses (the CLI
            builds the callable; "" = the shipped one, ``train all`` = the Stage I it just trained).
        init_weights: fine-tune from these weights (a ``.safetensors`` of this ``model`` config);
            "" = random init. A resumed run continues from its own checkpoint instead.
    """

    model: Stage2Config = field(default_factory=Stage2Config.fast)
    data: Stage2DataConfig = field(default_factory=Stage2DataConfig)
    noise: DetectionNoiseConfig = field(default_factory=DetectionNoiseConfig)
    pseudo_labels: PseudoLabelConfig = field(default_factory=PseudoLabelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=_default_train)
    root_source: str = "pseudo"  # release; "stage1" = paper
    root_jitter_mm: float = 64.0  # release: dispose_module.py PSEUDO_REF_JITTER_MM
    stage1_match_mm: float = 500.0  # ours
    threads: int = 1  # ours: 1 thread is much faster than 2 on a shared 2-core machine
    init_weights: str = ""  # ours
    stage1_checkpoint: str = ""  # ours: the Stage I of root_source "stage1" ("" = shipped; `train all`: its own)

    def __post_init__(self) -> None:
        check_choice(self.root_source, ROOT_SOURCES, "root_source", "root source")

    @classmethod
    def other_config_keys(cls) -> dict[str, tuple[str, str]]:
        """The keys of Stage I's configs, named as such in a --config error (:mod:`dispose.training.config_keys`)."""
        from dispose.training.config_keys import other_stage_keys
        return other_stage_keys("stage2")


@dataclass(frozen=True)
class Stage2Sample:
    """One training frame with A augmentation slots.

    Attributes:
        cameras: V original cameras (slot a sees ``augment_cameras(cameras, affines[a])``).
        affines: (A, V, 3, 3) pixel affines, slot 0 identity.
        keypoints: (A, V, M, J, 3) input detections per slot (px + score).
        roots: (P, 3) roots (jittered pseudo roots, or matched Stage I roots), mm.
        root_valid: (P,) bool.
        targets: curated pseudo-2D (A, V, P, J, 3), pseudo-3D (P, J, 4), person validity.
        anchors: (A, V, P, J, 3) the raw detection the pseudo-label association gave each slot per view
            (px + score, 0 = none), per slot; None when the model has ``anchor_mode="none"``.
    """

    cameras: Cameras
    affines: torch.Tensor
    keypoints: torch.Tensor
    roots: torch.Tensor
    root_valid: torch.Tensor
    targets: Stage2Targets
    anchors: torch.Tensor | None = None


def strip_ground_truth(frame: Frame) -> Frame:
    """The frame as a detector-only user would have it: no 3D ground truth, no detection identities."""
    views = tuple(replace(v, person_ids=None) for v in frame.views)
    meta = {k: v for k, v in frame.meta.items() if k != "activities"}
    return replace(frame, gt=None, views=views, meta=meta)


def solver_name(name: str) -> str:
    """The solver ``name`` stands for: ``auto`` = ``compose`` when its module exists, else ``mvpose``."""
    if name != "auto":
        return name
    return "compose" if importlib.util.find_spec("dispose.solvers.compose") is not None else "mvpose"


def make_solver(name: str) -> Callable:
    """The pseudo-label association solver :func:`solver_name` picks (from :mod:`dispose.solvers.registry`)."""
    return registry.make_solver(solver_name(name))


def select_pseudo_people(label: PseudoLabelFrame, min_joints: int, max_people: int) -> np.ndarray:
    """Indices of the accepted pseudo persons with >= ``min_joints`` joints, best score first."""
    ok = label.person_valid & ((label.joint_conf > 0).sum(1) >= min_joints)
    idx = np.flatnonzero(ok)
    return idx[np.argsort(-label.person_score[idx], kind="stable")][:max_people]


def gather_pseudo_2d(label: PseudoLabelFrame, people: np.ndarray) -> np.ndarray:
    """(V, P, J, 3) curated pseudo-2D of the chosen persons (zeros where a person is not seen)."""
    V = len(label.poses2d)
    out = np.zeros((V, len(people), PANOPTIC15.num_joints, 3))
    for v in range(V):
        for p, q in enumerate(people):
            d = label.correspondences[q, v]
            if d >= 0:
                out[v, p] = label.poses2d[v][d]
    return out


def match_roots(pseudo_roots: np.ndarray, pseudo_ok: np.ndarray, predicted: np.ndarray,
                max_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Assign predicted roots (K, 3) to pseudo persons (P, 3): (P, 3) roots and (P,) matched flags."""
    P = len(pseudo_roots)
    roots, ok = np.zeros((P, 3)), np.zeros(P, dtype=bool)
    predicted = np.asarray(predicted, dtype=np.float64).reshape(-1, 3)
    if P == 0 or len(predicted) == 0:
        return roots, ok
    cost = np.linalg.norm(pseudo_roots[:, None] - predicted[None], axis=-1)
    cost = np.where(pseudo_ok[:, None], cost, np.inf)
    big = 1e12
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
    good = cost[rows, cols] < max_mm
    roots[rows[good]] = predicted[cols[good]]
    ok[rows[good]] = True
    return roots, ok


def make_sample(frame: Frame, label: PseudoLabelFrame, cfg: Stage2TrainConfig, rng: np.random.Generator,
                stage1_roots: RootsFn | None = None) -> Stage2Sample | None:
    """A :class:`Stage2Sample` from a frame's detections and pseudo-labels; None without a usable person.

    Reads ``frame.cameras`` and ``frame.views[v].poses`` only (never ``frame.gt``).
    """
    cams = frame.cameras
    people = select_pseudo_people(label, cfg.data.min_person_joints, cfg.model.decoder.max_instances)
    if len(people) == 0:
        return None
    p2d = gather_pseudo_2d(label, people)
    p3d = np.concatenate([label.poses3d[people], label.joint_conf[people][..., None]], axis=-1)
    roots, ok = roots_from_poses(label.poses3d[people], label.joint_conf[people] > 0)
    if cfg.root_source == "pseudo":
        roots = roots + rng.normal(0.0, cfg.root_jitter_mm, size=roots.shape)
    else:
        if stage1_roots is None:
            raise DisposeInputError("root_source 'stage1' needs Stage I roots", field="root_source",
                                    fix="pass stage1_roots=callable(frame) -> (K, 3), or use root_source 'pseudo'")
        roots, matched = match_roots(roots, ok, stage1_roots(frame), cfg.stage1_match_mm)
        ok = ok & matched
    if not ok.any():
        return None
    size = cams.image_size
    kp = stack_detections(frame.views).double()  # (V, M, J, 3)
    p2d_t = torch.from_numpy(p2d)
    gen = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
    affines = sample_slot_affines(size, cfg.augment, gen, keypoints=p2d_t)  # (A, V, 3, 3)
    kp_slots = torch.stack([augment_keypoints(kp, a, size) for a in affines]).float()
    p2d_slots = torch.stack([augment_keypoints(p2d_t, a, size) for a in affines])
    ok_t = torch.from_numpy(ok)
    targets = Stage2Targets(pseudo_2d=p2d_slots, image_size=size, person_valid=ok_t,
                            pseudo_3d=torch.from_numpy(p3d))
    anchors = None
    if cfg.model.decoder.anchor_mode == "detections":  # the association's raw detections, as at inference
        raw = gather_anchors([v.poses for v in frame.views], label.correspondences[people])
        anchors = torch.stack([augment_keypoints(raw, a, size) for a in affines])
    return Stage2Sample(cams, affines, kp_slots, torch.from_numpy(roots), ok_t, targets, anchors)


def bank_files(d: Stage2DataConfig) -> list[Path]:
    """The Panoptic ground-truth files of the pose bank of ``d`` (``pose_source`` "bank" or "mixed"); none is a
    :class:`DisposeInputError` naming ``data.bank_sequences`` (``train all`` checks it before Stage I trains)."""
    root = Path(d.data_root) if d.data_root else default_data_root()
    paths = sorted(p for s in d.bank_sequences for p in (root / "panoptic" / s).glob(PANOPTIC_GT_GLOB[2:]))
    if not paths:
        raise DisposeInputError(f"no Panoptic ground truth for {list(d.bank_sequences)} under {root}",
                                file=root / "panoptic", field="data.bank_sequences",
                                fix="set DISPOSE_DATA / data.data_root, or data.pose_source 'procedural'")
    return paths


class PseudoLabelSource:
    """``source(step, rng) -> [Stage2Sample] * batch_size`` from synthetic frames, a recording or given frames.

    Args:
        cfg: the run's config (``cfg.data.recording`` set: that recording's frames; with its
            ``pseudo_labels`` folder, their stored labels instead of the solver's).
        frames: optional frames to draw from instead of synthetic scenes or the recording (their
            ``gt`` is never read); pseudo-labels of fixed frames are computed once per frame and cached.
        stage1_roots: Stage I root callable for ``root_source="stage1"``.
    """

    def __init__(self, cfg: Stage2TrainConfig, frames: Sequence[Frame] | None = None,
                 stage1_roots: RootsFn | None = None):
        self.cfg = cfg
        rec = cfg.data.recording
        if frames is None and rec.enabled:
            frames = load_labelled_recording(rec)
        self.frames = None if frames is None else [strip_ground_truth(f) for f in frames]
        self.stage1_roots = stage1_roots
        self.solve = make_solver(cfg.data.solver)
        self._bank: PoseBank | None = None
        self._labels: dict[int, PseudoLabelFrame] = {}  # position in self.frames -> its label
        if rec.pseudo_labels and self.frames is not None:  # the recording's stored labels
            warn_other_settings(read_recording_labels(rec), cfg.pseudo_labels)
            warn_other_solver(rec, solver_name(cfg.data.solver))
            self._labels = dict(enumerate(stored_labels(rec, self.frames)))

    def bank(self) -> PoseBank | None:
        """The Panoptic pose bank (built once), None for procedural poses."""
        d = self.cfg.data
        if d.pose_source == "procedural":
            return None
        if self._bank is None:
            self._bank = PoseBank.from_panoptic_files(bank_files(d))
        return self._bank

    def synthetic_frame(self, seed: int, num_views: int) -> Frame:
        """One synthetic frame, ground truth already stripped."""
        d = self.cfg.data
        scene = SceneConfig(num_people=d.num_people, num_views=num_views, rig=d.rig, pose_source=d.pose_source,
                            bank_fraction=d.bank_fraction, area_mm=d.area_mm, noise=self.cfg.noise, seed=seed)
        return strip_ground_truth(generate_frames(scene, 1, bank=self.bank())[0])

    def _draw(self, rng: np.random.Generator) -> tuple[Frame, PseudoLabelFrame]:
        share = self.cfg.data.recording.synthetic_share if self.cfg.data.recording.enabled else 0.0
        if self.frames is not None and not (share > 0 and rng.random() < share):
            k = int(rng.integers(len(self.frames)))
            if k not in self._labels:
                self._labels[k] = label_frame(self.frames[k], self.solve, self.cfg.pseudo_labels)
            return self.frames[k], self._labels[k]
        lo, hi = self.cfg.data.views
        frame = self.synthetic_frame(int(rng.integers(0, 2**31 - 1)), int(rng.integers(lo, hi + 1)))
        return frame, label_frame(frame, self.solve, self.cfg.pseudo_labels)

    def sample(self, rng: np.random.Generator) -> Stage2Sample:
        for _ in range(self.cfg.data.max_resamples):
            frame, label = self._draw(rng)
            s = make_sample(frame, label, self.cfg, rng, self.stage1_roots)
            if s is not None:
                return s
        rec = self.cfg.data.recording
        where = f" (stored pseudo-labels {rec.pseudo_labels})" if rec.pseudo_labels and self.frames else ""
        raise DisposeInputError(f"no frame with a usable pseudo person in {self.cfg.data.max_resamples} draws{where}",
                                field="data", fix="check the detections (and that the labels were made with this "
                                                  "calibration) / lower data.min_person_joints")

    def __call__(self, step: int, rng: np.random.Generator, shard: Shard | None = None) -> list[Stage2Sample]:
        """``batch_size`` samples drawn with ``rng`` (under torchrun: each rank its own, :func:`rank_rng`)."""
        rng = rank_rng(rng, shard)
        return [self.sample(rng) for _ in range(self.cfg.train.batch_size)]


def sample_losses(model: torch.nn.Module, s: Stage2Sample, loss_cfg: LossConfig):
    """:class:`~dispose.regression.losses.Stage2Losses` of one sample, all slots (``model`` may be DDP)."""
    outs = [model(augment_cameras(s.cameras, a), s.keypoints[i], s.roots, s.root_valid,
                  None if s.anchors is None else s.anchors[i])
            for i, a in enumerate(s.affines)]
    return stage2_losses(stack_slots(outs), s.targets, loss_cfg)


def stage2_loss(model: torch.nn.Module, batch: Sequence[Stage2Sample],
                loss_cfg: LossConfig = LossConfig()) -> tuple[torch.Tensor, dict[str, float]]:
    """Mean total loss over the batch; parts: each term summed over layers (unweighted), batch mean."""
    totals, parts = [], {}
    for s in batch:
        res = sample_losses(model, s, loss_cfg)
        totals.append(res.total)
        for key, value in res.parts.items():
            term = key.rsplit("_", 1)[0]
            parts[term] = parts.get(term, 0.0) + float(value.detach()) / len(batch)
    return torch.stack(totals).mean(), parts


def train_stage2(out_dir: str | Path, cfg: Stage2TrainConfig = Stage2TrainConfig(), steps: int | None = None,
                 seed: int | None = None, resume: bool = True, progress: bool = True,
                 frames: Sequence[Frame] | None = None, stage1_roots: RootsFn | None = None) -> TrainSummary:
    """Train Stage II from pseudo-labels into ``out_dir``; export ``out_dir/model.safetensors`` (+ ``.yaml``).

    Args:
        out_dir: run folder (checkpoints/, log.jsonl, loss_curves.png, model.safetensors, model.yaml).
        cfg: the run's config; ``steps`` / ``seed`` override ``cfg.train.max_steps`` / ``seed``.
        resume: continue from ``out_dir/checkpoints``.
        progress: tqdm bar.
        frames: optional frames (detections + cameras; ground truth ignored) instead of synthetic scenes
            or ``cfg.data.recording``.
        stage1_roots: Stage I roots for ``cfg.root_source == "stage1"``.

    Returns:
        The loop's :class:`~dispose.training.loop.TrainSummary`; ``load_stage2(out_dir)`` loads the model.
    """
    tcfg = cfg.train
    tcfg = replace(tcfg, max_steps=int(steps) if steps is not None else tcfg.max_steps,
                   seed=int(seed) if seed is not None else tcfg.seed)
    cfg = replace(cfg, train=tcfg)
    if cfg.root_source == "stage1" and stage1_roots is None:
        raise DisposeInputError("root_source 'stage1' needs Stage I roots", field="root_source",
                                fix="pass stage1_roots=callable(frame) -> (K, 3), or use root_source 'pseudo'")
    torch.set_num_threads(cfg.threads)
    seed_everything(tcfg.seed)
    model = Stage2Model(cfg.model)
    if cfg.init_weights:
        load_model_weights(cfg.init_weights, model, strict=True)
    with run_folder_lock(out_dir):  # from the labelling on: a second run on the folder is refused at once
        source = PseudoLabelSource(cfg, frames, stage1_roots)
        with exporting_weights(model, cfg.model, Path(out_dir) / EXPORTED_WEIGHTS):
            summary = train(model, partial(stage2_loss, loss_cfg=cfg.loss), source, tcfg, out_dir,
                            config_to_save=cfg, resume=resume, progress=progress)
    return summary


__all__ = ["Stage2DataConfig", "Stage2TrainConfig", "Stage2Sample", "PseudoLabelSource", "make_sample",
           "strip_ground_truth", "stage2_loss", "train_stage2", "load_stage2", "match_roots"]
