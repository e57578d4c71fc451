"""Stage I training on synthetic scenes with pseudo-correspondences (``dispose train stage1``).

Data (:class:`Stage1DataConfig`): frames of synthetic people (procedural poses, or the
Panoptic ground-truth bank) seen by random rigs of ``views`` cameras (a new rig per
frame), or by a real Panoptic rig (``rig="CMU0"`` etc.). Their 2D detections come
from the scene generator's detector model. Or (``data.recording``) the frames of a user's
own recording (:mod:`dispose.data.recording`): its calibration and detections, no ground truth.

Labels: the training-free solver (``solve_compose``; ``solve_mvpose`` if it is missing)
runs on the same detections; a hyperedge is positive iff its tuple of detections equals
one pseudo-person's tuple (root nodes are 1:1 with detections; a pseudo-person detection
that is not a node, e.g. cut by the 10-slot limit, becomes the dustbin). The simulator's
true correspondences are used only with ``labels="oracle"`` (an ablation, recorded in the
saved config) and, always, for the validation metric (never for gradients).

A cache of ``cache_frames`` prepared frames (hypergraph + labels) is generated once,
deterministically from ``seed``; each step draws ``batch_size`` of them with the step's
generator and applies the release's view dropout on the graph: every labelled person seen
in more than ``view_dropout_min_views - 1`` views loses, with probability
``view_dropout_prob``, one random view's node (its edges disappear, its label row takes
the dustbin there; the exact result of rebuilding the hypergraph without it, except for
sub-edges whose full test would change). Loss: the release's diffusion loss with one t
per graph (:func:`dispose.assignment.diffusion.diffusion_loss`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import safetensors.torch
import torch

from dispose.assignment.diffusion import corrupt, diffusion_loss, encode_gt_assignment, step_projection
from dispose.assignment.config import cpu_hypergraph
from dispose.assignment.model import (FrameGraph, PreparedFrame, Stage1Batch, Stage1Config, Stage1Model, collate,
                                      prepare_frame)
from dispose.assignment.types import DUSTBIN
from dispose.checks import check_choice
from dispose.configio import config_to_dict
from dispose.data.calibration import PANOPTIC_SETUPS
from dispose.data.frames import Frame
from dispose.data.paths import default_data_root
from dispose.data.recording import RecordingConfig, recording_fingerprint, synthetic_count
from dispose.data.synthetic import PoseBank, SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write
from dispose.solvers import registry
from dispose.evaluation import AssociationEvaluator
from dispose.geometry import Cameras
from dispose.training.checkpoint import load_model_weights
from dispose.training.distributed import Shard, is_main_process, rank_rng
from dispose.training.loop import TrainConfig, TrainSummary, exporting_weights, run_folder_lock, train
from dispose.training.recorded_labels import load_labelled_recording, stored_labels, warn_other_solver
from dispose.training.schedule import OptimConfig

LABEL_MODES = ("pseudo", "oracle")
RIGS = ("random", *PANOPTIC_SETUPS)  # random ring/dome rigs, or a Panoptic camera setup
POSE_SOURCES = ("procedural", "bank", "mixed")
EXPORT_NAME = "stage1.safetensors"
CACHE_NAME = "stage1_data_cache.safetensors"
# ours: the held-out validation scenes (random rigs): 5 views (Shelf's count) and 1-4 people
VAL_VIEWS = 5
VAL_PEOPLE = (1, 4)
# Stream numbers of the data generators (cache frames, validation frames).
CACHE_STREAM, VAL_STREAM = 11, 12


@dataclass(frozen=True)
class Stage1DataConfig:
    """Where Stage I training frames and labels come from (see the module docstring)."""

    rig: str = "random"  # "random" (ring/dome rigs, new per frame) or a Panoptic setup such as "CMU0"
    views: tuple[int, int] = (3, 8)  # random rigs: cameras per frame, inclusive range
    people: tuple[int, int] = (1, 5)  # people per frame, inclusive range
    pose_source: str = "procedural"  # "procedural", "bank" or "mixed" (Panoptic GT pose bank)
    panoptic_calibration: str = "panoptic/160906_band1/calibration_160906_band1.json"  # under $DISPOSE_DATA
    labels: str = "pseudo"  # "pseudo" (training-free solver) or "oracle" (ABLATION: simulator truth)
    pseudo_solver: str = "compose"  # "compose" (falls back to "mvpose" when it is not available) or "mvpose"
    view_dropout_prob: float = 0.2  # release: _MATCHING_DROP_PROB (root_regression_net.py)
    view_dropout_min_views: int = 3  # release: persons seen in > 2 views
    cache_frames: int = 384  # ours: prepared frames generated once, drawn with replacement
    val_frames: int = 24  # ours: fixed 5-view synthetic frames for the validation metric
    seed: int = 0
    # ours: train on your own recording instead of synthetic scenes (no ground truth needed: the solver
    # labels it); empty = synthetic scenes. Validation stays on synthetic frames (it needs true identities).
    recording: RecordingConfig = field(default_factory=RecordingConfig)

    def __post_init__(self) -> None:
        if self.labels not in LABEL_MODES:
            raise DisposeInputError(f"unknown labels {self.labels!r}", field="data.labels", fix=f"use {LABEL_MODES}")
        check_choice(self.pose_source, POSE_SOURCES, "data.pose_source", "pose source")
        check_choice(self.rig, RIGS, "data.rig", "rig")
        if self.seed < 0:
            raise DisposeInputError(f"seed must be >= 0, got {self.seed}", field="data.seed", fix="e.g. seed: 0")
        if not 1 <= self.views[0] <= self.views[1] or not 1 <= self.people[0] <= self.people[1]:
            raise DisposeInputError("views and people must be (min, max) ranges >= 1", field="data.views",
                                    fix="e.g. views=(3, 8), people=(1, 5)")
        if self.cache_frames < 1:
            raise DisposeInputError("cache_frames must be >= 1", field="data.cache_frames", fix="use 768")
        if self.recording.enabled and self.labels == "oracle":
            raise DisposeInputError("recordings have no true correspondences", field="data.labels",
                                    fix="train on recordings with pseudo labels")


def _cpu_model() -> Stage1Config:
    return Stage1Config(hypergraph=cpu_hypergraph())  # the shipped run's pruning (assignment.config)


def _cpu_train() -> TrainConfig:
    # ours: a ~10-15 minute CPU run (release: 25k steps, warmup 1000, batch 2 per GPU)
    return TrainConfig(max_steps=1500, batch_size=4, log_every=25, ckpt_every=250, eval_every=250,
                       monitor="val_correct_edge_rate", keep_last=2, seed=925,
                       optim=OptimConfig(lr=5e-4, warmup_steps=100, cosine_span="after_warmup"))


@dataclass(frozen=True)
class Stage1TrainConfig:
    """A Stage I run: model, data and loop settings (saved with every checkpoint)."""

    model: Stage1Config = field(default_factory=_cpu_model)
    data: Stage1DataConfig = field(default_factory=Stage1DataConfig)
    train: TrainConfig = field(default_factory=_cpu_train)
    # ours: fine-tune from these weights (a .safetensors of this ``model`` config); "" = random init.
    # A resumed run continues from its own checkpoint instead.
    init_weights: str = ""

    @classmethod
    def other_config_keys(cls) -> dict[str, tuple[str, str]]:
        """The keys of Stage II's configs, named as such in a --config error (:mod:`dispose.training.config_keys`)."""
        from dispose.training.config_keys import other_stage_keys
        return other_stage_keys("stage1")


@dataclass(frozen=True)
class TrainSample:
    """One cached training frame: its graph and label rows (P, V) of node indices (DUSTBIN = absent)."""

    graph: FrameGraph
    rows: torch.Tensor


@dataclass(frozen=True)
class Stage1TrainBatch:
    """A collated batch, its positive edges (E,) bool, one t per graph (B,) and the noise (E,) float64."""

    batch: Stage1Batch
    positive: torch.Tensor
    t: torch.Tensor
    noise: torch.Tensor


# ----------------------------------------------------------------------------- data
def panoptic_rig(cfg: Stage1DataConfig, data_root: Path | None = None) -> Cameras:
    """The cameras of Panoptic setup ``cfg.rig`` from ``$DISPOSE_DATA/<panoptic_calibration>``."""
    from dispose.data.calibration import read_panoptic_calibration
    path = (data_root or default_data_root()) / cfg.panoptic_calibration
    if not path.is_file():
        raise DisposeInputError("Panoptic calibration not found", file=path, field="--rig",
                                fix="set DISPOSE_DATA to the data root, or use --rig random")
    return read_panoptic_calibration(path, setup=cfg.rig)


def scene_frame(cfg: Stage1DataConfig, index: int, stream: int, cameras: Cameras | None = None,
                bank: PoseBank | None = None, views: int | None = None) -> Frame:
    """Synthetic frame ``index`` of a data stream, a pure function of (cfg.seed, stream, index)."""
    rng = np.random.default_rng([cfg.seed, stream, index])
    V = int(rng.integers(cfg.views[0], cfg.views[1] + 1)) if views is None else views
    seed = int(rng.integers(0, 2**31 - 1))
    scene = SceneConfig(num_people=cfg.people, num_views=V, rig="real" if cameras is not None else "random",
                        pose_source=cfg.pose_source, seed=seed)
    return replace(generate_frames(scene, 1, cameras=cameras, bank=bank)[0], index=index)


def make_solver(name: str) -> tuple[Callable, str]:
    """The pseudo-label solver and its name."""
    return registry.make_solver(name), name


def detection_to_node(prepared: PreparedFrame) -> list[torch.Tensor]:
    """Per view, (n + 1,) long node index of detection rows 0..n-1 (-1 if not a node); n = last node's row + 1."""
    out = []
    for det in prepared.det_index:
        n = int(det.max()) + 1 if det.numel() else 0
        table = torch.full((n + 1,), DUSTBIN, dtype=torch.long)
        table[det] = torch.arange(det.shape[0])
        out.append(table)
    return out


def rows_from_detections(det_rows: torch.Tensor, prepared: PreparedFrame) -> torch.Tensor:
    """(P, V) detection rows (DUSTBIN = absent) -> node rows; detections that are no node become DUSTBIN."""
    maps = detection_to_node(prepared)
    cols = []
    for v, table in enumerate(maps):
        d = det_rows[:, v].long()
        ok = (d >= 0) & (d < table.shape[0] - 1)
        cols.append(torch.where(ok, table[d.clamp(0, table.shape[0] - 1)], torch.full_like(d, DUSTBIN)))
    rows = torch.stack(cols, 1) if cols else det_rows.new_zeros(det_rows.shape[0], 0)
    return rows[(rows != DUSTBIN).sum(1) >= 1]


def oracle_det_rows(frame: Frame) -> torch.Tensor:
    """(P, V) the simulator's true detection rows of each GT person (ABLATION / evaluation only)."""
    P = frame.gt.num_people if frame.gt is not None else 0
    rows = torch.full((P, len(frame.views)), DUSTBIN, dtype=torch.long)
    for v, view in enumerate(frame.views):
        if view.person_ids is None:
            raise DisposeInputError("oracle labels need synthetic person_ids", field="ViewDetections.person_ids",
                                    fix="train with pseudo labels")
        pid = torch.as_tensor(np.asarray(view.person_ids), dtype=torch.long)
        real = torch.nonzero(pid >= 0).flatten()
        rows[pid[real], v] = real
    return rows


def sample_from_rows(frame: Frame, model_cfg: Stage1Config, det_rows: torch.Tensor) -> TrainSample:
    """Prepare one frame with its (P, V) labelled detection rows (DUSTBIN = not seen)."""
    prepared = prepare_frame(frame, model_cfg)
    return TrainSample(prepared.graph, rows_from_detections(det_rows, prepared))


def make_sample(frame: Frame, model_cfg: Stage1Config, labels: str, solve: Callable | None) -> TrainSample:
    """Prepare one frame and label it (pseudo: ``solve(cams, views)``; oracle: simulator truth)."""
    det_rows = oracle_det_rows(frame) if labels == "oracle" else solve(frame.cameras, frame.views).edges
    return sample_from_rows(frame, model_cfg, det_rows)


def recording_samples(cfg: Stage1TrainConfig, frames: Sequence[Frame], solve: Callable | None,
                      progress: bool) -> list[TrainSample]:
    """The recording's training samples: labelled by ``solve``, or from ``data.recording.pseudo_labels``."""
    from tqdm.auto import tqdm
    rec = cfg.data.recording
    bar = partial(tqdm, desc="stage1 data (recording)", disable=not progress)
    if not rec.pseudo_labels:
        return [make_sample(f, cfg.model, cfg.data.labels, solve) for f in bar(frames)]
    stored = stored_labels(rec, frames)
    warn_other_solver(rec, cfg.data.pseudo_solver)
    return [sample_from_rows(f, cfg.model, torch.as_tensor(lab.correspondences, dtype=torch.long))
            for f, lab in bar(list(zip(frames, stored)))]


def build_cache(cfg: Stage1TrainConfig, progress: bool = True, data_root: Path | None = None,
                recorded: Sequence[Frame] | None = None) -> tuple[list[TrainSample], str]:
    """The training cache and the name of the solver that labelled it (``"oracle"`` for the ablation).

    ``cache_frames`` synthetic frames; or the recording's frames (``recorded`` when the caller has
    loaded them already, else :func:`load_labelled_recording`; labelled by the solver or from the
    recording's ``pseudo_labels`` folder), plus
    :func:`~dispose.data.recording.synthetic_count` synthetic ones for ``recording.synthetic_share``,
    at most ``cache_frames`` of them.
    """
    from tqdm.auto import tqdm
    d = cfg.data
    solve, name = (None, "oracle") if d.labels == "oracle" else make_solver(d.pseudo_solver)
    samples: list[TrainSample] = []
    synthetic = d.cache_frames
    if d.recording.enabled:
        frames = load_labelled_recording(d.recording) if recorded is None else recorded
        samples = recording_samples(cfg, frames, solve, progress)
        synthetic = min(synthetic_count(len(samples), d.recording.synthetic_share), d.cache_frames)
        if synthetic == 0:
            return samples, name
    cams = None if d.rig == "random" else panoptic_rig(d, data_root)
    bank = PoseBank.from_panoptic(data_root or default_data_root()) if d.pose_source != "procedural" else None
    cache = [make_sample(scene_frame(d, i, CACHE_STREAM, cams, bank), cfg.model, d.labels, solve)
             for i in tqdm(range(synthetic), desc="stage1 data", disable=not progress)]
    return samples + cache, name


def cache_key(cfg: Stage1TrainConfig) -> str:
    """What the cache depends on: the data config, the model's node / hypergraph settings and, for a
    recording, its files' sizes and modification times."""
    key = {"data": config_to_dict(cfg.data), "nodes": config_to_dict(cfg.model.nodes),
           "hypergraph": config_to_dict(cfg.model.hypergraph)}
    if cfg.data.recording.enabled:  # a recording's files may change under the same paths
        key["files"] = recording_fingerprint(cfg.data.recording)
    return json.dumps(key, sort_keys=True)


def save_cache(path: Path, cache: Sequence[TrainSample], solver: str, key: str) -> None:
    """Write the cache as safetensors (no pickle), atomically; ``key`` and ``solver`` go to the metadata."""
    tensors = {}
    for i, s in enumerate(cache):
        for f in fields(FrameGraph):
            value = getattr(s.graph, f.name)
            # clone: frames of one fixed rig share their image_size tensor, which safetensors refuses
            tensors[f"{i}.{f.name}"] = torch.as_tensor(value).contiguous().clone()
        tensors[f"{i}.rows"] = s.rows.contiguous()
    meta = {"key": key, "solver": solver, "count": str(len(cache))}
    atomic_write(path, lambda tmp: safetensors.torch.save_file(tensors, tmp, metadata=meta))


def load_cache(path: Path, key: str) -> tuple[list[TrainSample], str] | None:
    """The cache written by :func:`save_cache` for the same ``key``, else None."""
    if not path.is_file():
        return None
    with safetensors.safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
        if meta.get("key") != key:
            return None
        t = {k: f.get_tensor(k) for k in f.keys()}
    cache = []
    for i in range(int(meta["count"])):
        kw = {f.name: t[f"{i}.{f.name}"] for f in fields(FrameGraph)}
        kw["num_nodes"] = tuple(int(n) for n in kw["num_nodes"].tolist())
        cache.append(TrainSample(FrameGraph(**kw), t[f"{i}.rows"]))
    return cache, meta["solver"]


def drop_nodes(graph: FrameGraph, rows: torch.Tensor, drop: torch.Tensor) -> tuple[FrameGraph, torch.Tensor]:
    """Remove the nodes ``drop`` (M,) bool: their edges vanish, indices are renumbered, rows get DUSTBIN."""
    if not bool(drop.any()):
        return graph, rows
    V = graph.num_views
    keep = ~drop
    view = graph.node_view
    counts = torch.tensor(graph.num_nodes, dtype=torch.long)
    start = torch.cumsum(counts, 0) - counts
    local = torch.arange(view.shape[0]) - start[view]
    new_counts = torch.bincount(view[keep], minlength=V)
    new_start = torch.cumsum(new_counts, 0) - new_counts
    new_local = torch.cumsum(keep.long(), 0) - 1 - new_start[view]
    n = max(int(counts.max()), 1)
    table = torch.full((V, n + 1), DUSTBIN, dtype=torch.long)  # column n = the dustbin
    table[view, local] = torch.where(keep, new_local, torch.full_like(new_local, DUSTBIN))

    def remap(e: torch.Tensor) -> torch.Tensor:
        return table[torch.arange(V)[None, :], torch.where(e == DUSTBIN, torch.full_like(e, n), e)]

    edges = remap(graph.edges)
    alive = ~((edges == DUSTBIN) & (graph.edges != DUSTBIN)).any(1) & (edges != DUSTBIN).any(1)
    new = FrameGraph(edges=edges[alive], cue=graph.cue[alive], num_nodes=tuple(new_counts.tolist()),
                     node_xy=graph.node_xy[keep], node_score=graph.node_score[keep], node_pose=graph.node_pose[keep],
                     node_view=view[keep], image_size=graph.image_size)
    return new, remap(rows)


def view_dropout(sample: TrainSample, rng: np.random.Generator, prob: float, min_views: int) -> TrainSample:
    """Release view dropout: labelled persons in >= ``min_views`` views lose one view with ``prob``."""
    rows = sample.rows
    if prob <= 0 or rows.shape[0] == 0:
        return sample
    real = (rows != DUSTBIN).numpy()
    hit = (real.sum(1) >= min_views) & (rng.random(rows.shape[0]) < prob)
    start = np.cumsum((0,) + sample.graph.num_nodes[:-1])
    drop = torch.zeros(sample.graph.node_view.shape[0], dtype=torch.bool)
    for p in np.flatnonzero(hit):  # loop over the few dropped persons, not over edges
        v = int(rng.choice(np.flatnonzero(real[p])))
        drop[int(start[v]) + int(rows[p, v])] = True
    graph, rows = drop_nodes(sample.graph, rows, drop)
    return TrainSample(graph, rows)


def positive_edges(edges: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """(E,) bool: the edge's tuple equals one of the label rows (P, V)."""
    if rows.shape[0] == 0 or edges.shape[0] == 0:
        return torch.zeros(edges.shape[0], dtype=torch.bool)
    return (edges[:, None, :] == rows[None, :, :]).all(-1).any(1)


def train_batch(samples: Sequence[TrainSample], cfg: Stage1TrainConfig, rng: np.random.Generator) -> Stage1TrainBatch:
    """Dropout, collate, positives, timesteps and noise of a batch (all from ``rng``)."""
    d, diff = cfg.data, cfg.model.diffusion
    samples = [view_dropout(s, rng, d.view_dropout_prob, d.view_dropout_min_views) for s in samples]
    batch = collate([s.graph for s in samples], cfg.model)
    positive = torch.cat([positive_edges(s.graph.edges, s.rows) for s in samples])
    t = torch.as_tensor(rng.integers(diff.min_train_t, diff.num_train_steps, len(samples)), dtype=torch.long)
    noise = torch.as_tensor(rng.standard_normal(batch.support.num_edges))
    return Stage1TrainBatch(batch, positive, t, noise)


def batch_fn(cache: Sequence[TrainSample], cfg: Stage1TrainConfig) -> Callable[..., Stage1TrainBatch]:
    """``(step, rng, shard=None) -> batch`` for :func:`train`: ``batch_size`` cached frames drawn with
    ``rng`` (under torchrun: each rank its own ``batch_size`` frames, :func:`rank_rng`)."""
    def get(step: int, rng: np.random.Generator, shard: Shard | None = None) -> Stage1TrainBatch:
        rng = rank_rng(rng, shard)
        idx = rng.integers(0, len(cache), cfg.train.batch_size)
        return train_batch([cache[int(i)] for i in idx], cfg, rng)
    return get


def stage1_loss(model: torch.nn.Module, tb: Stage1TrainBatch, cfg: Stage1Config) -> tuple[torch.Tensor, dict]:
    """The release's Stage I loss of a batch (``model`` may be DDP-wrapped: only its forward is called)."""
    support = tb.batch.support
    gt = encode_gt_assignment(tb.positive, support, cfg.diffusion, cfg.sinkhorn)
    x_t = corrupt(gt.u0, tb.t, support, cfg.diffusion, cfg.sinkhorn, noise=tb.noise)
    raw = model(tb.batch, x_t, tb.t)
    loss, parts = diffusion_loss(raw, gt.x0, gt.u0, step_projection(support, cfg.sinkhorn), cfg.diffusion)
    return loss, {**parts, "positives": float(tb.positive.sum()) / max(tb.batch.num_frames, 1)}


# ----------------------------------------------------------------------------- validation
def validation_frames(cfg: Stage1TrainConfig) -> list[tuple[PreparedFrame, list[np.ndarray]]]:
    """Fixed synthetic frames (random rigs of :data:`VAL_VIEWS` views, :data:`VAL_PEOPLE` people), prepared,
    with the simulator's person ids (metric only)."""
    out = []
    for i in range(cfg.data.val_frames):
        f = scene_frame(replace(cfg.data, people=VAL_PEOPLE), i, VAL_STREAM, views=VAL_VIEWS)
        out.append((prepare_frame(f, cfg.model), [np.asarray(v.person_ids) for v in f.views]))
    return out


def association_metrics(model: Stage1Model, val: Sequence[tuple[PreparedFrame, list[np.ndarray]]]) -> dict:
    """Correct-hyperedge rate and frame error rate of ``model`` on prepared frames."""
    ev = AssociationEvaluator()
    outs = model.associate_prepared([p for p, _ in val])
    for (_, ids), o in zip(val, outs):
        ev.add_frame(o.association.edges.numpy(), ids)
    r = ev.result()
    rate = r.correct_edge_rate if r.num_edges else 0.0
    return {"val_correct_edge_rate": float(rate), "val_frame_error_rate": float(r.frame_error_rate),
            "val_edges_per_frame": r.num_edges / max(r.num_frames, 1)}


# ----------------------------------------------------------------------------- entry point
def train_stage1(cfg: Stage1TrainConfig, out_dir: str | Path, resume: bool = False, progress: bool = True,
                 data_root: Path | None = None, recorded: Sequence[Frame] | None = None) -> TrainSummary:
    """Train Stage I, write ``out_dir/checkpoints`` (resumable), curves, and ``out_dir/stage1.safetensors``.

    ``recorded``: the frames of ``cfg.data.recording`` when the caller has loaded them already.
    """
    out_dir = Path(out_dir)
    with run_folder_lock(out_dir):  # from the data cache on: a second run on the folder is refused at once
        key = cache_key(cfg)
        loaded = load_cache(out_dir / CACHE_NAME, key)
        if loaded is None:
            loaded = build_cache(cfg, progress and is_main_process(), data_root, recorded)
            if is_main_process():  # under torchrun every rank builds the same cache; rank 0 writes it
                save_cache(out_dir / CACHE_NAME, *loaded, key)
        cache, solver = loaded
        if cfg.data.labels == "pseudo" and solver != cfg.data.pseudo_solver:
            cfg = replace(cfg, data=replace(cfg.data, pseudo_solver=solver))  # record what was used
        val = validation_frames(cfg)
        torch.manual_seed(cfg.train.seed)
        model = Stage1Model(cfg.model)
        if cfg.init_weights:
            load_model_weights(cfg.init_weights, model, strict=True)
        model_cfg = cfg.model
        with exporting_weights(model, cfg.model, out_dir / EXPORT_NAME):
            summary = train(model, lambda m, b: stage1_loss(m, b, model_cfg), batch_fn(cache, cfg), cfg.train,
                            out_dir, config_to_save=cfg, resume=resume, progress=progress,
                            evaluate=lambda m, step: association_metrics(m, val))
    return summary
