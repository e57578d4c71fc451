"""``dispose train stage1|stage2|all``: self-supervised training (see docs/stage1.md)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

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
    try:
        return config_from_dict(cls, merge(config_to_dict(cls()), data))
    except DisposeInputError as e:
        raise DisposeInputError(str(e), file=path, field="--config") from None


def stage1_config(args):
    """The Stage I run config: the defaults, then ``--config`` YAML values, then the command-line flags."""
    from dispose.training.stage1 import Stage1TrainConfig
    cfg = load_overrides(Stage1TrainConfig, args.config)
    data = replace(cfg.data, rig=args.rig or RANDOM_RIG)
    if args.oracle_labels:
        data = replace(data, labels="oracle")
    train = cfg.train
    if args.steps is not None:
        if args.steps < 1:
            raise DisposeInputError(f"--steps must be >= 1, got {args.steps}", field="--steps", fix="e.g. --steps 1500")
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
    summary = train_stage1(cfg, out, resume=bool(args.resume))
    print(f"stage1: trained {summary.steps} steps ({summary.wall_s:.0f} s); final loss {summary.final_loss}; "
          f"best val_correct_edge_rate {summary.best_metric}")
    print(f"weights: {out / EXPORT_NAME}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def _run_stage2(args, out: Path) -> None:
    from dispose.training.stage2 import Stage2TrainConfig, train_stage2
    if args.oracle_labels:
        raise DisposeInputError("--oracle-labels applies to Stage I only", field="--oracle-labels",
                                fix="Stage II always trains from 2D pseudo-labels")
    if args.rig not in (None, RANDOM_RIG):
        raise DisposeInputError(f"--rig {args.rig} is not supported for Stage II", field="--rig",
                                fix="Stage II trains on random rigs (--rig random)")
    cfg = load_overrides(Stage2TrainConfig, args.config)
    summary = train_stage2(out, cfg, steps=args.steps, seed=args.seed, resume=bool(args.resume))
    print(f"stage2: trained {summary.steps} steps ({summary.wall_s:.0f} s); final loss {summary.final_loss}")
    print(f"weights: {out / 'model.safetensors'}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def run(args) -> int:
    out = Path(args.out)
    if args.stage == "all" and args.config is not None:
        raise DisposeInputError("--config holds one stage's config", field="--config",
                                fix="train the stages separately to give each its own config")
    if args.stage in ("stage1", "all"):
        _run_stage1(args, out / "stage1" if args.stage == "all" else out)
    if args.stage in ("stage2", "all"):
        _run_stage2(args, out / "stage2" if args.stage == "all" else out)
    return 0
