"""The run config of ``dispose train``: defaults, ``--config`` YAML, flags, ``--init``, ``--resume``.

Order for a new run: the stage's defaults, then the YAML values, then the flags (``--rig``,
``--oracle-labels``, the recording flags (``--pseudo-labels`` among them), ``--roots``, ``--steps``,
``--seed``), then ``--init``
(the checkpoint's model config and weights). A resumed run (``--resume`` on a folder with
checkpoints) starts from the config saved in its latest checkpoint instead of the defaults, so
flags left out keep the run's settings; flags that would *change* a setting other than the step
count are refused, naming the key (a run must not silently mix two sets of settings).
"""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import yaml

from dispose.checks import check_choice
from dispose.configio import changed_keys, config_from_dict, config_to_dict
from dispose.errors import DisposeInputError

RANDOM_RIG = "random"
SHIPPED = "shipped"  # --init shipped: fine-tune the checkpoints that ship with dispose
RESUMABLE_CHANGES = ("train.max_steps",)  # what a resumed run may change: how long it runs
# the recording's paths, which a resumed run may change when the files moved: the saved path is gone, the new one exists
RELOCATABLE_PATHS = ("data.recording.calibration", "data.recording.detections", "data.recording.pseudo_labels")


def _moved(key: str, was, now, rec=None) -> bool:
    """True when ``key`` is a recording path whose saved value no longer exists while the new one does,
    and (``rec``: the resumed run's RecordingConfig, with the new paths and the saved digests) the files
    there are the run's: the calibration and detections by :func:`recording_files_digest`, stored
    pseudo-labels by their digest (checked by :func:`with_labels_digest`). A run that recorded no digest
    cannot be moved."""
    if not (key in RELOCATABLE_PATHS and isinstance(was, str) and isinstance(now, str) and was and now
            and not Path(was).exists() and Path(now).exists()):
        return False
    if rec is None:
        return True
    if key.endswith("pseudo_labels"):
        return bool(rec.pseudo_labels_digest)
    from dispose.data.recording import recording_files_digest
    return bool(rec.files_digest) and recording_files_digest(rec.calibration, rec.detections, rec.cameras,
                                                          rec.setup) == rec.files_digest


def with_files_digest(cfg, saved):
    """A new run on a recording records :func:`recording_files_digest` of its files; a resumed one keeps
    the saved digest (its config starts from ``saved``)."""
    rec = cfg.data.recording
    if saved is not None or not rec.enabled:
        return cfg
    from dispose.data.recording import recording_files_digest
    digest = recording_files_digest(rec.calibration, rec.detections, rec.cameras, rec.setup)
    return replace(cfg, data=replace(cfg.data, recording=replace(rec, files_digest=digest)))


def check_recording_unchanged(cfg, out: Path) -> None:
    """A resumed run on a recording must find its files where the run says and as they were when it
    started (:func:`recording_files_digest`: the files' names and sizes); a run that recorded no digest
    is not checked."""
    rec = cfg.data.recording
    if not rec.enabled or not rec.files_digest:
        return
    for path, flag in ((rec.calibration, "--calibration"), (rec.detections, "--detections")):
        if not Path(path).exists():
            raise DisposeInputError(f"the run's recording is not at {path} any more", file=out, field=flag,
                                    fix="pass --calibration and --detections at its new place (the same files are "
                                        "accepted), or start a new --out")
    from dispose.data.recording import recording_files_digest
    if recording_files_digest(rec.calibration, rec.detections, rec.cameras, rec.setup) != rec.files_digest:
        raise DisposeInputError(f"the recording's files changed since the run started (the calibration or the "
                                f"detection files in {rec.detections} differ in names or sizes)", file=out,
                                field="--calibration, --detections",
                                fix="restore the files the run started with, or train on the new ones in a new --out")


def merge(base: dict, override: dict) -> dict:
    """``base`` with the keys of ``override`` replaced, recursively for nested mappings."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def load_overrides(cls, path: str | None, base=None):
    """``base`` (default ``cls()``) with a (partial) YAML file's values on top."""
    base = cls() if base is None else base
    if path is None:
        return base
    from dispose.configio import read_yaml
    data = read_yaml(path, field="--config")  # one line: file, line, column; missing / folder / not a mapping
    return config_from_dict(cls, merge(config_to_dict(base), data), file=path)  # errors name the key path


def check_flags(args) -> None:
    """``--steps`` / ``--seed`` / ``--rig`` / ``--roots`` errors name the flag."""
    from dispose.training.stage1 import RIGS
    if args.steps is not None and args.steps < 1:
        raise DisposeInputError(f"--steps must be >= 1, got {args.steps}", field="--steps", fix="e.g. --steps 1500")
    if args.seed is not None and args.seed < 0:
        raise DisposeInputError(f"--seed must be >= 0, got {args.seed}", field="--seed", fix="e.g. --seed 925")
    if args.rig is not None:
        check_choice(args.rig, RIGS, "--rig", "rig")
    if getattr(args, "roots", None) is not None and args.stage == "stage1":
        raise DisposeInputError("--roots sets Stage II's training roots", field="--roots",
                                fix="use it with `train stage2` or `train all`")


def check_stage2_flags(args) -> None:
    """The flags Stage II refuses (checked before ``train all`` starts Stage I)."""
    if args.oracle_labels:
        raise DisposeInputError("--oracle-labels applies to Stage I only", field="--oracle-labels",
                                fix="Stage II always trains from 2D pseudo-labels")
    if args.rig not in (None, RANDOM_RIG):
        raise DisposeInputError(f"--rig {args.rig} is not supported for Stage II", field="--rig",
                                fix="Stage II trains on random rigs (--rig random)")


def recording_config(args, base):
    """``base`` (a :class:`~dispose.data.recording.RecordingConfig`) with ``--calibration`` /
    ``--detections`` / ``--frames`` / ``--synthetic-share`` / ``--pseudo-labels`` (absolute paths);
    None when no recording flag is given."""
    from dispose.cli.common import check_recording_files, parse_image_size, parse_range
    frames = parse_range(getattr(args, "frames", None))
    share = getattr(args, "synthetic_share", None)
    labels = getattr(args, "pseudo_labels", None)
    size = parse_image_size(getattr(args, "image_size", None))
    if size is not None:
        base = replace(base, image_size=size)
    reading = reading_flags(args)
    base = replace(base, **{key: value for key, (_, value) in reading.items()})
    if not (args.calibration or args.detections):
        if size is not None and not base.enabled:
            raise DisposeInputError("--image-size applies to training on a recording", field="--image-size",
                                    fix="give --calibration FILE --detections DIR with it, or drop --image-size")
        for flag, value in (("--frames", frames), ("--synthetic-share", share), ("--pseudo-labels", labels),
                            *reading.values()):
            if value is not None and not base.enabled:
                raise DisposeInputError(f"{flag} applies to training on a recording", field=flag,
                                        fix=f"give --calibration FILE --detections DIR with it, or drop {flag}")
        if frames is None and share is None and labels is None and size is None and not reading:
            return None
        return _with_extras(base, frames, share, labels)
    check_recording_files(args.calibration, args.detections)
    out = replace(base, calibration=str(Path(args.calibration).resolve()),
                  detections=str(Path(args.detections).resolve()))
    return _with_extras(out, frames, share, labels)


def reading_flags(args) -> dict:
    """The recording-reading flags given on the command line (``--cameras``, ``--setup``, ``--min-score``,
    ``--first-frame``, as ``dispose predict``'s), as ``{RecordingConfig field: (flag, value)}``; a flag at
    its default counts as not given (the config's value stays)."""
    from dispose.cli.common import reading_values
    from dispose.data.recording import READING_FLAGS
    values = reading_values(args)
    return {key: (flag, values[key]) for key, flag in READING_FLAGS.items() if values[key]}


def _with_extras(rec, frames: range | None, share: float | None, labels: str | None):
    if frames is not None:
        rec = replace(rec, frames=(frames.start, frames.stop))
    if share is not None:
        if not 0.0 <= share < 1.0:
            raise DisposeInputError(f"--synthetic-share must lie in [0, 1), got {share:g}", field="--synthetic-share",
                                    fix="e.g. --synthetic-share 0.5 (as many synthetic frames as recorded ones)")
        rec = replace(rec, synthetic_share=float(share))
    if labels is not None:
        from dispose.training.recorded_labels import labels_folder
        rec = replace(rec, pseudo_labels=str(labels_folder(labels).resolve()))
    return rec


# ----------------------------------------------------------------------------- --init

def init_path(args, stage: str) -> str | None:
    """The checkpoint ``--init`` names for ``stage`` (None = shipped; ``train all``: RUN/stage1, RUN/stage2)."""
    if args.init == SHIPPED:
        return None
    return str(Path(args.init) / stage) if args.stage == "all" else args.init


def _init_fix(args, stage: str) -> str:
    if args.stage == "all":
        return "pass a `dispose train all` folder (holding stage1/ and stage2/), or --init shipped"
    other = "stage2" if stage == "stage1" else "stage1"
    return (f"pass a `dispose train {stage}` run folder or its weights, e.g. RUN/{stage} of a `train all` run, "
            f"or --init shipped (a {other} checkpoint belongs to `train {other}`)")


def init_source(args, stage: str):
    """(weights file, model config) of the checkpoint ``--init`` names for ``stage``, the weights
    checked against the config (so a bad ``--init`` fails before any data is made)."""
    path = init_path(args, stage)
    try:
        if stage == "stage1":
            from dispose.assignment.model import Stage1Model
            from dispose.pipeline.learned import read_stage1_config, resolve_checkpoint
            from dispose.training.checkpoint import load_model_weights
            weights, cfg_path = resolve_checkpoint(path, flag="--init")
            model_cfg = read_stage1_config(cfg_path)
            load_model_weights(weights, Stage1Model(model_cfg), strict=True)
            return weights, model_cfg
        from dispose.regression.model import load_stage2, resolve_stage2_weights
        weights = resolve_stage2_weights(path, flag="--init")
        return weights, load_stage2(weights).cfg  # also checks that the weights fit their config
    except DisposeInputError as e:  # the loaders' own fixes speak of --checkpoint / the shipped model
        raise DisposeInputError(e.message, file=e.file, field="--init", fix=_init_fix(args, stage)) from None


def with_init(cfg, args, stage: str):
    """``cfg`` fine-tuning from ``--init``: the checkpoint's weights and its model config."""
    if getattr(args, "init", None) is None:
        return cfg
    weights, model = init_source(args, stage)
    return replace(cfg, model=model, init_weights=str(weights.resolve()))


# ----------------------------------------------------------------------------- --resume

def saved_run_config(cls, out: Path) -> tuple[object, int | None]:
    """The config saved in the latest readable checkpoint of the run folder ``out`` and that checkpoint's step
    ((None, None) without one; a damaged newer one is moved aside, with a warning: :func:`load_latest`)."""
    from dispose.configio import load_config
    from dispose.training.checkpoint import load_latest
    from dispose.training.loop import CHECKPOINT_DIR
    folder = Path(out) / CHECKPOINT_DIR
    state = load_latest(folder) if folder.is_dir() else None
    if state is None:
        return None, None
    try:
        return load_config(cls, state.path / "config.yaml"), state.step
    except DisposeInputError:
        _refuse_other_stage(cls, out, state.path / "config.yaml")
        raise


def _refuse_other_stage(cls, out: Path, path: Path) -> None:
    """Raise a plain error when ``path`` (a checkpoint's config that ``cls`` cannot read) is the other
    stage's run config."""
    from dispose.configio import load_config
    from dispose.training.stage1 import Stage1TrainConfig
    from dispose.training.stage2 import Stage2TrainConfig
    stages = {Stage1TrainConfig: "stage1", Stage2TrainConfig: "stage2"}
    for other, name in stages.items():
        if other is cls:
            continue
        try:
            load_config(other, path)
        except DisposeInputError:
            continue
        raise DisposeInputError(f"this is a {name} run, not a {stages[cls]} one", file=out, field="--out",
                                fix=f"resume it with `dispose train {name} --out {out} --resume`, or use another "
                                    "--out") from None


def check_resume(saved, cfg, out: Path) -> None:
    """A resumed run may only run longer: any other changed setting is an error naming it."""
    diff = [(k, a, b) for k, a, b in changed_keys(config_to_dict(saved), config_to_dict(cfg))
            if k not in RESUMABLE_CHANGES]
    rec = cfg.data.recording
    moved = {k for k, a, b in diff if _moved(k, a, b, rec)}
    for k, a, b in diff:
        if k in moved:
            print(f"--resume: {k.split('.')[-1]} moved from {a} (gone) to {b} (the same files)")
    diff = [(k, a, b) for k, a, b in diff if k not in moved]
    if diff:
        shown = "; ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in diff[:4])
        more = f" (and {len(diff) - 4} more)" if len(diff) > 4 else ""
        raise DisposeInputError(f"the flags or --config would change the run's settings: {shown}{more}",
                                file=out, field=diff[0][0],
                                fix="leave those flags out (--resume keeps the run's settings; --steps may grow), "
                                    "or start a new --out")


def with_labels_digest(cfg, saved):
    """A new run on stored pseudo-labels records their digest; a resumed one (whose config starts
    from ``saved``, digest included) must find the same labels (a changed folder path is left to
    :func:`check_resume`, which names the key)."""
    rec = cfg.data.recording
    if not rec.pseudo_labels:
        return cfg
    from dispose.training.recorded_labels import check_digest, labels_digest
    if saved is not None:
        was = saved.data.recording.pseudo_labels
        if was == rec.pseudo_labels:
            check_digest(saved.data.recording)
        elif _moved("data.recording.pseudo_labels", was, rec.pseudo_labels):  # the moved folder: the same labels?
            check_digest(replace(rec, pseudo_labels_digest=saved.data.recording.pseudo_labels_digest))
        return cfg
    digest = labels_digest(rec.pseudo_labels)
    return replace(cfg, data=replace(cfg.data, recording=replace(rec, pseudo_labels_digest=digest)))


# ----------------------------------------------------------------------------- the stages

# ours: --steps shortens a new run's default warmup to at most this share of the steps
WARMUP_SHARE = 0.1
WARMUP_KEY = ("train", "optim", "warmup_steps")


def config_sets(path: str | None, keys: tuple[str, ...]) -> bool:
    """Whether the YAML config at ``path`` (None: no config) gives the nested key ``keys``."""
    if path is None:
        return False
    node = yaml.safe_load(Path(path).read_text()) or {}  # load_overrides has read and checked it
    for key in keys:
        if not isinstance(node, dict) or key not in node:
            return False
        node = node[key]
    return True


def refit_text(saved_train, max_steps: int, resume_step: int | None) -> str | None:
    """The line for a resumed run that ``max_steps`` makes longer than its saved ``train`` settings: its cosine
    is re-fitted to the new length from the resume step on (the loop sets that step's rate), so the rate jumps."""
    if resume_step is None or max_steps <= saved_train.max_steps:
        return None
    from dispose.training.schedule import lr_factor
    optim = saved_train.optim
    before, after = (optim.lr * lr_factor(resume_step, optim, n) for n in (saved_train.max_steps, max_steps))
    return (f"--steps {max_steps}: the run was set for {saved_train.max_steps} steps; its learning-rate schedule is "
            f"re-fitted to {max_steps} (as if it had started with --steps {max_steps}): the rate at step {resume_step} "
            f"goes from {before:.3g} to {after:.3g}")


def _steps(train, steps: int | None, shorten_warmup: bool, new_run: bool, stage: str):
    """``--steps``: with ``shorten_warmup`` (a new Stage I run whose config does not give the warmup) the
    warmup is also shortened to <= ``WARMUP_SHARE`` of the steps, and a line says so; otherwise it is kept,
    with a warning when a new run's warmup outlasts it. ``stage``: the command's (``all`` takes no
    ``--config``: the hints say to train the stages one by one)."""
    if steps is None:
        return train
    wanted = train.optim.warmup_steps
    how = ("in --config" if stage != "all" else
           "in --config, training the stages one by one (`train all` takes no --config)")
    if not shorten_warmup:
        if new_run and wanted >= steps:
            warnings.warn(f"the warmup (train.optim.warmup_steps {wanted}) is not shorter than --steps {steps}: the "
                          f"learning rate never reaches its peak; set a shorter one {how}", stacklevel=3)
        return replace(train, max_steps=steps)
    warmup = min(wanted, max(int(steps * WARMUP_SHARE), 1))
    if warmup < wanted:
        print(f"--steps {steps}: the warmup is {warmup} step{'' if warmup == 1 else 's'} ({WARMUP_SHARE:.0%} of the run; "
              f"the default is {wanted}: "
              f"set train.optim.warmup_steps {how} to choose it)")
    return replace(train, max_steps=steps, optim=replace(train.optim, warmup_steps=warmup))


def stage1_config(args, out: Path | None = None):
    """The Stage I run config (module docstring); ``out`` = the run folder (default ``--out``)."""
    from dispose.training.stage1 import Stage1TrainConfig
    check_flags(args)
    out = Path(args.out) if out is None else out
    saved, saved_step = saved_run_config(Stage1TrainConfig, out) if args.resume else (None, None)
    cfg = load_overrides(Stage1TrainConfig, args.config, base=saved)
    data = cfg.data if args.rig is None else replace(cfg.data, rig=args.rig)
    if args.oracle_labels:
        data = replace(data, labels="oracle")
    recording = recording_config(args, data.recording)
    if recording is not None:
        data = replace(data, recording=recording)
    new_run = saved is None
    train = _steps(cfg.train, args.steps, new_run and not config_sets(args.config, WARMUP_KEY), new_run, args.stage)
    if args.seed is not None:
        train = replace(train, seed=args.seed)
        data = replace(data, seed=args.seed)
    if args.rig is not None and data.recording.enabled and data.recording.synthetic_share == 0:
        warnings.warn(f"--rig {args.rig} sets the rig of synthetic frames; this run trains on the recording's "
                      "rig only (add --synthetic-share to mix synthetic frames in)", stacklevel=2)
    cfg = with_files_digest(with_labels_digest(with_init(replace(cfg, data=data, train=train), args, "stage1"), saved),
                            saved)
    if saved is not None:
        check_resume(saved, cfg, out)
        check_recording_unchanged(cfg, out)
        note = refit_text(saved.train, cfg.train.max_steps, saved_step)
        if note:
            print(note)
    return cfg


def stage2_config(args, out: Path | None = None):
    """The Stage II run config (module docstring); ``out`` = the run folder (default ``--out``)."""
    from dispose.training.stage2 import Stage2TrainConfig
    out = Path(args.out) if out is None else out
    saved, saved_step = saved_run_config(Stage2TrainConfig, out) if args.resume else (None, None)
    cfg = load_overrides(Stage2TrainConfig, args.config, base=saved)
    recording = recording_config(args, cfg.data.recording)
    if recording is not None:
        cfg = replace(cfg, data=replace(cfg.data, recording=recording))
    if getattr(args, "roots", None) is not None:
        cfg = replace(cfg, root_source=args.roots)
    # Stage II keeps its warmup (50 steps by default, Stage2TrainConfig)
    cfg = replace(cfg, train=_steps(cfg.train, args.steps, False, saved is None, args.stage))
    if args.seed is not None:
        cfg = replace(cfg, train=replace(cfg.train, seed=args.seed))
    cfg = with_files_digest(with_labels_digest(with_init(cfg, args, "stage2"), saved), saved)
    if saved is not None:
        check_resume(saved, cfg, out)
        check_recording_unchanged(cfg, out)
        note = refit_text(saved.train, cfg.train.max_steps, saved_step)
        if note:
            print(note)
    return cfg
