"""``dispose train stage1|stage2|all``: self-supervised training (see docs/stage1.md)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

from dispose.checks import check_choice
from dispose.configio import config_from_dict, config_to_dict
from dispose.data.recording import TO_THE_END
from dispose.errors import DisposeInputError

RANDOM_RIG = "random"
SHIPPED = "shipped"  # --init shipped: fine-tune the checkpoints that ship with dispose


def merge(base: dict, override: dict) -> dict:
    """``base`` with the keys of ``override`` replaced, recursively for nested mappings."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def load_overrides(cls, path: str | None):
    """``cls()`` with a (partial) YAML file's values on top: unspecified keys keep *this run's* defaults."""
    if path is None:
        return cls()
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise DisposeInputError(f"cannot read config: {e}", file=path, field="--config") from None
    if not isinstance(data, dict):
        raise DisposeInputError("the config must be a YAML mapping", file=path, field="--config")
    return config_from_dict(cls, merge(config_to_dict(cls()), data), file=path)  # errors name the key path


def check_flags(args) -> None:
    """``--steps`` / ``--seed`` / ``--rig`` errors name the flag (the config checks would name the config key)."""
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


def check_out(out: Path, resume: bool) -> None:
    """A run folder with checkpoints needs ``--resume`` (checked before any data is generated)."""
    from dispose.training.checkpoint import list_checkpoints
    from dispose.training.loop import CHECKPOINT_DIR
    if not resume and list_checkpoints(out / CHECKPOINT_DIR):
        raise DisposeInputError("the run folder already holds checkpoints", file=out, field="--out",
                                fix="pass --resume to continue that run, or use another --out")


def trained_text(summary) -> str:
    """What a run did: ``trained N steps``, after a resume ``trained N new steps (M in total)``."""
    if summary.start_step == 0:
        return f"trained {summary.steps} step{'' if summary.steps == 1 else 's'}"
    new = summary.steps - summary.start_step
    return f"trained {new} new step{'' if new == 1 else 's'} ({summary.steps} in total)"


def recording_config(args, base):
    """``base`` (a :class:`~dispose.data.recording.RecordingConfig`) with ``--calibration`` /
    ``--detections`` / ``--frames`` (absolute paths); None when no recording flag is given."""
    from dispose.cli.common import parse_range
    frames = parse_range(getattr(args, "frames", None))
    if not (args.calibration or args.detections):
        if frames is not None:
            raise DisposeInputError("--frames selects frames of a recording", field="--frames",
                                    fix="give --calibration FILE --detections DIR with it, or drop --frames")
        return None
    if not (args.calibration and args.detections):
        flag = "--detections" if args.calibration else "--calibration"
        raise DisposeInputError(f"training on a recording needs {flag} too", field=flag,
                                fix="give --calibration FILE and --detections DIR together")
    for flag, path in (("--calibration", args.calibration), ("--detections", args.detections)):
        if not Path(path).exists():
            raise DisposeInputError("not found", file=path, field=flag, fix="check the path")
    out = replace(base, calibration=str(Path(args.calibration).resolve()),
                  detections=str(Path(args.detections).resolve()))
    return out if frames is None else replace(out, frames=(frames.start, frames.stop))


def recording_text(recording, solver: str) -> str:
    """The line a run on a recording prints first."""
    start, stop = recording.frames
    span = "" if (start, stop) == (0, TO_THE_END) else f", frames {start}:{stop if stop != TO_THE_END else 'end'}"
    return (f"training on the recording {recording.detections} ({recording.calibration}{span}), "
            f"pseudo labels from {solver}")


def init_path(args, stage: str) -> str | None:
    """The checkpoint ``--init`` names for ``stage`` (None = shipped; ``train all``: RUN/stage1, RUN/stage2)."""
    if args.init == SHIPPED:
        return None
    return str(Path(args.init) / stage) if args.stage == "all" else args.init


def init_source(args, stage: str):
    """(weights file, model config) of the checkpoint ``--init`` names for ``stage``."""
    path = init_path(args, stage)
    if stage == "stage1":
        from dispose.pipeline.learned import read_stage1_config, resolve_checkpoint
        weights, cfg_path = resolve_checkpoint(path, flag="--init")
        return weights, read_stage1_config(cfg_path)
    from dispose.regression.model import load_stage2, resolve_stage2_weights
    weights = resolve_stage2_weights(path, flag="--init")
    return weights, load_stage2(weights).cfg  # also checks that the weights fit their config


def with_init(cfg, args, stage: str):
    """``cfg`` fine-tuning from ``--init``: the checkpoint's weights and its model config."""
    if getattr(args, "init", None) is None:
        return cfg
    weights, model = init_source(args, stage)
    return replace(cfg, model=model, init_weights=str(weights.resolve()))


def stage1_config(args):
    """The Stage I run config: the defaults, then ``--config`` YAML values, then the command-line flags."""
    from dispose.training.stage1 import Stage1TrainConfig
    check_flags(args)
    cfg = load_overrides(Stage1TrainConfig, args.config)
    data = cfg.data if args.rig is None else replace(cfg.data, rig=args.rig)
    if args.oracle_labels:
        data = replace(data, labels="oracle")
    recording = recording_config(args, data.recording)
    if recording is not None:
        data = replace(data, recording=recording)
    train = cfg.train
    if args.steps is not None:
        train = replace(train, max_steps=args.steps,
                        optim=replace(train.optim, warmup_steps=min(train.optim.warmup_steps, max(args.steps // 10, 1))))
    if args.seed is not None:
        train = replace(train, seed=args.seed)
        data = replace(data, seed=args.seed)
    return with_init(replace(cfg, data=data, train=train), args, "stage1")


def _run_stage1(args, out: Path) -> None:
    from dispose.training.stage1 import EXPORT_NAME, train_stage1
    cfg = stage1_config(args)
    if cfg.data.labels == "oracle":
        print("ABLATION: training on the simulator's true correspondences (--oracle-labels)")
    if cfg.data.recording.enabled:
        print(recording_text(cfg.data.recording, cfg.data.pseudo_solver) + "; validation on synthetic frames")
    if cfg.init_weights:
        print(f"fine-tuning from {cfg.init_weights} (its model config replaces the run's)")
    summary = train_stage1(cfg, out, resume=bool(args.resume))
    print(f"stage1: {trained_text(summary)} ({summary.wall_s:.0f} s); final loss {summary.final_loss}; "
          f"best val_correct_edge_rate {summary.best_metric}")
    print(f"weights: {out / EXPORT_NAME}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def check_stage2_flags(args) -> None:
    """The flags Stage II refuses (checked before ``train all`` starts Stage I)."""
    if args.oracle_labels:
        raise DisposeInputError("--oracle-labels applies to Stage I only", field="--oracle-labels",
                                fix="Stage II always trains from 2D pseudo-labels")
    if args.rig not in (None, RANDOM_RIG):
        raise DisposeInputError(f"--rig {args.rig} is not supported for Stage II", field="--rig",
                                fix="Stage II trains on random rigs (--rig random)")


def stage2_config(args):
    """The Stage II run config: the defaults, then ``--config`` YAML values, then the recording flags."""
    from dispose.training.stage2 import Stage2TrainConfig
    cfg = load_overrides(Stage2TrainConfig, args.config)
    recording = recording_config(args, cfg.data.recording)
    if recording is not None:
        cfg = replace(cfg, data=replace(cfg.data, recording=recording))
    if getattr(args, "roots", None) is not None:
        cfg = replace(cfg, root_source=args.roots)
    return with_init(cfg, args, "stage2")


def _run_stage2(args, out: Path, stage1_run: Path | None = None) -> None:
    """Train Stage II; ``stage1_run``: the Stage I that ``train all`` just trained (its roots for
    ``root_source: stage1``)."""
    from dispose.training.stage2 import train_stage2
    cfg = stage2_config(args)
    if cfg.data.recording.enabled:
        print(recording_text(cfg.data.recording, cfg.data.solver))
    if cfg.init_weights:
        print(f"fine-tuning from {cfg.init_weights} (its model config replaces the run's)")
    roots = None
    if cfg.root_source == "stage1":  # the paper's coupling: Stage II learns from Stage I's roots
        from dispose.pipeline.learned import resolve_checkpoint, stage1_roots_fn
        source = stage1_run if stage1_run is not None else (cfg.stage1_checkpoint or None)
        weights, _ = resolve_checkpoint(source, flag="stage1_checkpoint")
        cfg = replace(cfg, stage1_checkpoint=str(weights.resolve()))
        roots = stage1_roots_fn(weights)
        print(f"Stage II roots from Stage I ({weights})")
    summary = train_stage2(out, cfg, steps=args.steps, seed=args.seed, resume=bool(args.resume),
                           stage1_roots=roots)
    print(f"stage2: {trained_text(summary)} ({summary.wall_s:.0f} s); final loss {summary.final_loss}")
    print(f"weights: {out / 'model.safetensors'}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def run(args) -> int:
    out = Path(args.out)
    if args.stage == "all" and args.config is not None:
        raise DisposeInputError("--config holds one stage's config", field="--config",
                                fix="train the stages separately to give each its own config")
    # every check before any stage runs: `train all` must not fail after a finished Stage I
    check_flags(args)
    if args.stage in ("stage2", "all"):
        check_stage2_flags(args)
    if getattr(args, "init", None) is not None:  # a bad --init fails before any stage trains
        for stage in (("stage1", "stage2") if args.stage == "all" else (args.stage,)):
            init_source(args, stage)
    outs = {"stage1": out / "stage1", "stage2": out / "stage2"} if args.stage == "all" else {args.stage: out}
    for folder in outs.values():
        check_out(folder, bool(args.resume))
    if "stage1" in outs:
        _run_stage1(args, outs["stage1"])
    if "stage2" in outs:
        _run_stage2(args, outs["stage2"], outs.get("stage1"))
    return 0
