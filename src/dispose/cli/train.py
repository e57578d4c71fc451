"""``dispose train stage1|stage2|all``: self-supervised training (see docs/stage1.md)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

from dispose.checks import check_choice
from dispose.configio import config_from_dict, config_to_dict
from dispose.errors import DisposeInputError

RANDOM_RIG = "random"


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


def stage1_config(args):
    """The Stage I run config: the defaults, then ``--config`` YAML values, then the command-line flags."""
    from dispose.training.stage1 import Stage1TrainConfig
    check_flags(args)
    cfg = load_overrides(Stage1TrainConfig, args.config)
    data = cfg.data if args.rig is None else replace(cfg.data, rig=args.rig)
    if args.oracle_labels:
        data = replace(data, labels="oracle")
    if args.calibration or args.detections:
        if not (args.calibration and args.detections):
            flag = "--detections" if args.calibration else "--calibration"
            raise DisposeInputError(f"training on a recording needs {flag} too", field=flag,
                                    fix="give --calibration FILE and --detections DIR together")
        for flag, path in (("--calibration", args.calibration), ("--detections", args.detections)):
            if not Path(path).exists():
                raise DisposeInputError("not found", file=path, field=flag, fix="check the path")
        data = replace(data, calibration=str(Path(args.calibration).resolve()),
                       detections=str(Path(args.detections).resolve()))
    train = cfg.train
    if args.steps is not None:
        train = replace(train, max_steps=args.steps,
                        optim=replace(train.optim, warmup_steps=min(train.optim.warmup_steps, max(args.steps // 10, 1))))
    if args.seed is not None:
        train = replace(train, seed=args.seed)
        data = replace(data, seed=args.seed)
    return replace(cfg, data=data, train=train)


def _run_stage1(args, out: Path) -> None:
    from dispose.training.stage1 import EXPORT_NAME, train_stage1
    cfg = stage1_config(args)
    if cfg.data.labels == "oracle":
        print("ABLATION: training on the simulator's true correspondences (--oracle-labels)")
    if cfg.data.recorded:
        print(f"training on the recording {cfg.data.detections} ({cfg.data.calibration}), pseudo labels from "
              f"{cfg.data.pseudo_solver}; validation on synthetic frames")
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
    if args.calibration or args.detections:
        raise DisposeInputError("training on a recording is implemented for Stage I only",
                                field="--calibration" if args.calibration else "--detections",
                                fix="use `dispose train stage1` with them; Stage II trains on synthetic scenes")


def _run_stage2(args, out: Path) -> None:
    from dispose.training.stage2 import Stage2TrainConfig, train_stage2
    cfg = load_overrides(Stage2TrainConfig, args.config)
    summary = train_stage2(out, cfg, steps=args.steps, seed=args.seed, resume=bool(args.resume))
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
    outs = {"stage1": out / "stage1", "stage2": out / "stage2"} if args.stage == "all" else {args.stage: out}
    for folder in outs.values():
        check_out(folder, bool(args.resume))
    if "stage1" in outs:
        _run_stage1(args, outs["stage1"])
    if "stage2" in outs:
        _run_stage2(args, outs["stage2"])
    return 0
