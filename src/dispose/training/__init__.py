"""Layer 5: the generic, model-agnostic training machinery (see docs/training.md).

- :mod:`~dispose.training.schedule`: :class:`OptimConfig`, Adam, warmup + cosine schedule;
- :mod:`~dispose.training.checkpoint`: atomic safetensors checkpoints, resume, key migration, export;
- :mod:`~dispose.training.loop`: :class:`TrainConfig` and :func:`train`;
- :mod:`~dispose.training.distributed`: torchrun / DDP context, per-rank batch shards;
- :mod:`~dispose.training.seeding`: seeds and generator states;
- :mod:`~dispose.training.logbook`: the ``log.jsonl`` records;
- :mod:`~dispose.training.curves`: loss-curve PNGs.

Stage I and Stage II trainers supply a model, a ``loss_fn(model, batch) -> (loss, parts)``
and a batch callable ``(step, rng[, shard]) -> batch``, and call :func:`train`.
"""
from dispose.training.checkpoint import (CheckpointState, apply_weights, export_weights, exported_config_path,
                                         latest_checkpoint, list_checkpoints, load_checkpoint, load_latest,
                                         load_model_weights, migrate_keys, save_checkpoint)
from dispose.training.curves import CurvesConfig, plot_loss_curves
from dispose.training.distributed import (DistContext, Shard, batch_source, init_distributed, move_to,
                                          shutdown_distributed, unwrap_model, wrap_model)
from dispose.training.loop import TrainConfig, TrainingInterrupted, TrainSummary, train
from dispose.training.schedule import OptimConfig, lr_factor, make_optimizer, make_scheduler
from dispose.training.seeding import seed_everything, seed_step, step_rng

__all__ = [
    "CheckpointState", "apply_weights", "export_weights", "exported_config_path", "latest_checkpoint",
    "list_checkpoints", "load_checkpoint", "load_latest", "load_model_weights", "migrate_keys", "save_checkpoint",
    "CurvesConfig", "plot_loss_curves",
    "DistContext", "Shard", "batch_source", "init_distributed", "move_to", "shutdown_distributed",
    "unwrap_model", "wrap_model",
    "TrainConfig", "TrainingInterrupted", "TrainSummary", "train",
    "OptimConfig", "lr_factor", "make_optimizer", "make_scheduler",
    "seed_everything", "seed_step", "step_rng",
]
