"""The learned methods: ``dispose-stage1`` (Stage I association + triangulation) and ``dispose``.

``dispose-stage1``: :class:`~dispose.assignment.model.Stage1Model` associates the frame's
detections across views (projected diffusion on the root hypergraph), then the associated
detections are triangulated and filtered exactly as for the training-free methods
(:func:`~dispose.pipeline.methods.poses_from_association`).

``dispose``: Stage I as above, then the Stage II pose decoder refines every person from its
Stage I pose, anchored on its associated detections (:mod:`dispose.pipeline.refine`).
``--checkpoint`` names the Stage I checkpoint, ``--stage2-checkpoint`` the Stage II one.

Checkpoints (``checkpoint=None`` = the shipped one in ``dispose/checkpoints/stage1``):
a ``.safetensors`` file with its YAML beside it, a folder holding ``model.safetensors``
(+ ``model.yaml`` or ``config.yaml``) or ``stage1.safetensors`` (a training run's export),
or a run folder / ``checkpoints`` folder (its latest step).
"""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from dispose.assignment.model import Stage1Config, Stage1Model
from dispose.configio import config_from_dict, read_yaml
from dispose.data.duplicates import without_duplicates
from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.pipeline.methods import Method, PipelineConfig, poses_from_association, warn_if_one_camera
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.refine import with_stage2
from dispose.regression.refiner import make_stage2_refiner
from dispose.threads import torch_threads
from dispose.training.checkpoint import exported_config_path, latest_checkpoint, load_model_weights
from dispose.weights import check_safetensors

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "stage1"
# the camera counts the shipped Stage I checkpoint was trained on (Stage1DataConfig.views of its run,
# docs/stage1.md); beyond them it misses people (measured on 12-camera synthetic rigs, docs/results.md)
SHIPPED_STAGE1_VIEWS = (3, 8)
WEIGHT_NAMES = ("model.safetensors", "stage1.safetensors")
CONFIG_NAMES = ("model.yaml", "config.yaml")


def resolve_checkpoint(path: str | Path | None, flag: str = "--checkpoint") -> tuple[Path, Path]:
    """(weights file, config YAML) of a Stage I checkpoint given in any of the module's forms.

    ``flag``: the command-line flag that named ``path`` (in the errors).
    """
    p = DEFAULT_CHECKPOINT if path is None else Path(path)
    if not p.exists():
        raise DisposeInputError("no such file or folder", file=p, field=flag,
                                fix="check the path: pass a run folder of `dispose train stage1` or its "
                                    f"stage1.safetensors, or leave {flag} out for the shipped model")
    if p.is_file() and p.suffix != ".safetensors":
        raise DisposeInputError("not a checkpoint's weights (.safetensors)", file=p, field=flag,
                                fix="pass a run folder of `dispose train stage1` or its stage1.safetensors, "
                                    f"or leave {flag} out for the shipped model")
    if p.is_file():
        check_safetensors(p, flag)  # a damaged file is named as such, whatever lies beside it
        cfg = exported_config_path(p)
        if not cfg.is_file():
            cfg = p.parent / "config.yaml"
        if cfg.is_file():
            return p, cfg
        raise DisposeInputError("no config YAML beside the weights", file=p, field=flag,
                                fix=f"put {exported_config_path(p).name} (the Stage1Config) next to it")
    if p.is_dir():
        for w in WEIGHT_NAMES:
            if (p / w).is_file():
                for c in (exported_config_path(p / w),) + tuple(p / n for n in CONFIG_NAMES):
                    if c.is_file():
                        return check_safetensors(p / w, flag), c
        for folder in (p / "checkpoints", p):
            step = latest_checkpoint(folder) if folder.is_dir() else None
            if step is not None:
                return check_safetensors(step / WEIGHT_NAMES[0], flag), step / CONFIG_NAMES[1]
    raise DisposeInputError("no Stage I checkpoint found", file=p, field=flag,
                            fix="pass a run folder of `dispose train stage1`, its stage1.safetensors, "
                                f"or leave {flag} out for the shipped model")


def read_stage1_config(path: Path, flag: str | None = None) -> Stage1Config:
    """A :class:`Stage1Config` from its YAML, or from a training run's YAML (its ``model`` section).
    ``flag``: the command-line flag that named the checkpoint (in the errors)."""
    try:
        data = read_yaml(path, field=flag)
    except DisposeInputError as e:
        raise DisposeInputError(f"cannot read the checkpoint config: {e.message}", file=path, field=flag,
                                fix=e.fix) from None
    if isinstance(data, dict) and "model" in data and isinstance(data["model"], dict):
        data = data["model"]
    if isinstance(data, dict) and {"encoder", "decoder"} & set(data):
        raise DisposeInputError("this is a Stage II checkpoint (its config has encoder/decoder sections)", file=path,
                                field=flag, fix="give it to `--stage2-checkpoint` or `train stage2 --init`; Stage I "
                                                "needs a `dispose train stage1` checkpoint")
    try:
        return config_from_dict(Stage1Config, data, file=path)  # errors name the file and the key path
    except DisposeInputError as e:
        if flag is None:
            raise
        raise DisposeInputError(f"{e.field}: {e.message}" if e.field else e.message, file=e.file, field=flag,
                                fix=e.fix) from None


def check_stage1_checkpoint(path: str | Path | None, flag: str = "--checkpoint") -> Path:
    """The weights file of a Stage I checkpoint (:func:`resolve_checkpoint`), its config read (a Stage II
    checkpoint is refused), without building the model; errors name ``flag``."""
    weights, cfg_path = resolve_checkpoint(path, flag)
    read_stage1_config(cfg_path, flag)
    return weights


def load_stage1(checkpoint: str | Path | None = None, precision: str | None = None) -> Stage1Model:
    """The Stage I model of a checkpoint, in eval mode (``None`` = the shipped one).

    ``precision`` replaces the checkpoint's ``diffusion.sampling_precision`` (``None``: keep it).
    """
    weights, cfg_path = resolve_checkpoint(checkpoint)
    cfg = read_stage1_config(cfg_path)
    if precision is not None:
        cfg = replace(cfg, diffusion=replace(cfg.diffusion, sampling_precision=precision))
    model = Stage1Model(cfg)
    load_model_weights(weights, model, strict=True)
    return model.eval()


class Stage1Method:
    """``Frame -> FramePrediction``: Stage I association, then triangulation of the associated detections.

    :meth:`predict_batch` associates many frames in one batched diffusion run (faster per frame).
    """

    def __init__(self, model: Stage1Model, cfg: PipelineConfig, shipped: bool = False):
        self.model, self.cfg = model, cfg
        self.trained_views = SHIPPED_STAGE1_VIEWS if shipped else None  # a user's checkpoint: not known here
        self.views_seen: set[int] = set()  # warn once per camera count

    def _poses(self, frame: Frame, out) -> FramePrediction:
        return poses_from_association(frame.cameras, frame.views, out.association, self.cfg, frame.index)

    def _check_rig(self, frames: Sequence[Frame]) -> None:
        for V in sorted({f.num_views for f in frames} - self.views_seen):
            warn_if_one_camera(V, self.views_seen)
            self.views_seen.add(V)
            if self.trained_views is None or V < 2:
                continue
            lo, hi = self.trained_views
            train = f"train Stage I on {V}-camera rigs (dispose train stage1 --config with data.views)"
            if V < lo:
                warnings.warn(f"the shipped Stage I checkpoint was trained on {lo}-{hi} cameras; with {V} it may "
                              f"miss people: for this rig use --method mvpose (or mvpose+stage2), or {train}",
                              stacklevel=3)
            elif V > hi:  # measured: docs/results.md, "Rigs with more cameras" and the 31-camera dome crowd
                warnings.warn(f"the shipped Stage I checkpoint was trained on {lo}-{hi} cameras; with {V}, people "
                              "seen by many of them get only the dominant sub-edges (docs/stage1.md). On synthetic "
                              "10- and 12-camera rigs and on the 31-camera Panoptic dome it found 97-100 % of the "
                              f"people (docs/results.md); check the result (predict --figures), or {train}",
                              stacklevel=3)

    def __call__(self, frame: Frame) -> FramePrediction:
        frame = without_duplicates(frame, self.cfg.duplicates)
        self._check_rig([frame])
        with torch_threads(self.cfg.torch_threads):
            return self._poses(frame, self.model.associate([frame])[0])

    def predict_batch(self, frames: Sequence[Frame]) -> list[FramePrediction]:
        frames = [without_duplicates(f, self.cfg.duplicates) for f in frames]
        self._check_rig(frames)
        with torch_threads(self.cfg.torch_threads):
            return [self._poses(f, o) for f, o in zip(frames, self.model.associate(list(frames)))]


def stage1_roots_fn(checkpoint: str | Path | None = None) -> Callable[[Frame], np.ndarray]:
    """``frame -> (K, 3)`` the Stage I roots (mm) of a checkpoint (None = shipped), e.g. for Stage II
    training with ``root_source="stage1"`` (the paper's coupling); untriangulable roots are dropped."""
    model = load_stage1(checkpoint)

    def roots(frame: Frame) -> np.ndarray:
        found = model.associate([frame])[0].decoding.roots.detach().cpu().double().numpy().reshape(-1, 3)
        return found[np.isfinite(found).all(1) & (np.abs(found).sum(1) > 0)]
    return roots


def make_learned_method(name: str, cfg: PipelineConfig = PipelineConfig(),
                        checkpoint: str | Path | None = None, stage2_checkpoint: str | Path | None = None) -> Method:
    """The learned method ``name`` (``dispose-stage1`` or ``dispose``); ``None`` checkpoints = the shipped ones."""
    if name not in ("dispose-stage1", "dispose"):
        raise DisposeInputError(f"unknown learned method '{name}'", field="--method",
                                fix="use dispose-stage1 or dispose")
    first = Stage1Method(load_stage1(checkpoint, cfg.stage1_precision), cfg, shipped=checkpoint is None)
    if name == "dispose":
        return with_stage2(first, make_stage2_refiner(stage2_checkpoint, threads=cfg.torch_threads or None,
                                                      outlier_anchor_px=cfg.stage2_outlier_anchor_px), cfg.duplicates)
    return first
