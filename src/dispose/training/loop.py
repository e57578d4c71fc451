"""The generic training loop: seeded, resumable, data-parallel, NaN-safe.

:func:`train` runs ``max_steps`` optimiser steps of ``loss_fn(model, batch)``
with Adam + warmup/cosine (:mod:`~dispose.training.schedule`) and gradient
clipping. Batches come from an iterator, or (preferred) from a callable
``batches(step, rng)`` / ``batches(step, rng, shard)`` where ``rng`` is a numpy
Generator seeded by ``(seed, step)`` (the same on every rank, so ranks agree on
the global batch) and ``shard`` (:class:`~dispose.training.distributed.Shard`)
says which part of it this rank trains on.

Reproducibility: with ``reseed_each_step`` (default) the python, numpy and
torch generators are re-seeded from ``(seed, step, rank)`` before every step, so
every step is a pure function of the weights, the optimiser state and the step;
resuming from a checkpoint then gives bit-identical weights to an uninterrupted
run (with a callable batch source). Checkpoints also hold the RNG states.

Robustness: a non-finite loss or gradient norm skips the update (the weights
and Adam moments are untouched, the schedule advances), logs a warning and is
counted; ``max_consecutive_skips`` in a row stop the run. SIGINT / SIGTERM
(Ctrl-C) are deferred to the end of the current step, a checkpoint is written,
and :class:`TrainingInterrupted` (a ``KeyboardInterrupt``) is raised.
See docs/training.md for the output layout.
"""
from __future__ import annotations

import logging
import math
import re
import signal
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import torch

from dispose.checks import check_choice
from dispose.configio import changed_keys, config_to_dict
from dispose.errors import DisposeInputError
from dispose.fileio import lock_folder, remove_stale_temporaries, unlock
from dispose.training.checkpoint import (LATEST_FILE, apply_weights, checkpoint_name, export_weights, list_checkpoints,
                                         load_checkpoint, load_latest, save_checkpoint)
from dispose.training.curves import plot_loss_curves
from dispose.training.distributed import (DistContext, Shard, all_reduce_max, barrier, batch_source, gather_objects,
                                          init_distributed, is_main_process, move_to, shutdown_distributed,
                                          unwrap_model, wrap_model)
from dispose.training.logbook import LogWindow, append_record, truncate_log
from dispose.training.schedule import OptimConfig, make_optimizer, make_scheduler
from dispose.training.seeding import capture_rng_state, restore_rng_state, seed_step

logger = logging.getLogger(__name__)

LOG_FILE = "log.jsonl"
CURVES_FILE = "loss_curves.png"
CHECKPOINT_DIR = "checkpoints"
BEST_DIR = "best"
MONITOR_MODES = ("max", "min")
LossFn = Callable[[torch.nn.Module, Any], "tuple[torch.Tensor, Mapping[str, float]]"]


@dataclass(frozen=True)
class TrainConfig:
    """Settings of :func:`train` (defaults: the release's Panoptic pose training).

    Attributes:
        max_steps: optimiser steps (release: Panoptic 25k; Shelf 15k; Campus 15k/30k).
        batch_size: samples per rank and step (release: 2 per GPU, 4 for Campus).
        log_every: steps per log.jsonl record (means over the window).
        ckpt_every: steps between checkpoints (release: validation + checkpoint every 1000).
        keep_last: newest checkpoints kept (0 keeps all).
        eval_every: steps between calls of the ``evaluate`` callback (0: only at the end).
        monitor: metric of ``evaluate`` whose best value exports ``best/`` weights ("" = off)
            (release: val/RegressionMetrics_MAP or val/PCPMetrics_Average).
        monitor_mode: "max" or "min".
        seed: base seed (release: 925).
        optim: optimiser and schedule.
        device: "auto", "cpu" or "cuda".
        matmul_precision: torch.set_float32_matmul_precision (release: "high").
        reseed_each_step: re-seed all generators from (seed, step, rank) before each step.
        find_unused_parameters: DDP flag (release: DDP find-unused-parameters strategy).
        sync_batchnorm: SyncBatchNorm under DDP (release: backbone training only).
        max_consecutive_skips: non-finite steps in a row that abort the run.
        plot_curves: write loss_curves.png at every checkpoint and at the end.
    """

    max_steps: int = 25_000  # release: configs/task/pose.yaml (Panoptic)
    batch_size: int = 2  # release: 2 per GPU
    log_every: int = 50
    ckpt_every: int = 1000  # release: val_check_interval 1000
    keep_last: int = 3
    eval_every: int = 1000  # release: val_check_interval 1000
    monitor: str = ""
    monitor_mode: str = "max"
    seed: int = 925  # release
    optim: OptimConfig = field(default_factory=OptimConfig)
    device: str = "auto"
    matmul_precision: str = "high"  # release: float32_matmul_precision
    reseed_each_step: bool = True
    find_unused_parameters: bool = True  # release: ddp_find_unused_parameters_true
    sync_batchnorm: bool = False
    max_consecutive_skips: int = 100
    plot_curves: bool = True

    def __post_init__(self) -> None:
        minimum = {"max_steps": 1, "batch_size": 1, "log_every": 1, "ckpt_every": 1, "max_consecutive_skips": 1,
                   "keep_last": 0, "eval_every": 0, "seed": 0}
        for name, low in minimum.items():
            if getattr(self, name) < low:
                raise DisposeInputError(f"{name} must be >= {low}, got {getattr(self, name)}", field=f"train.{name}",
                                        fix=f"e.g. {name}: {getattr(TrainConfig, name)}")
        check_choice(self.monitor_mode, MONITOR_MODES, "train.monitor_mode", "monitor_mode")


@dataclass(frozen=True)
class TrainSummary:
    """What :func:`train` did.

    Attributes:
        steps: optimiser steps completed (max_steps unless a batch iterator ran out).
        start_step: 0, or the checkpoint step the run resumed from.
        skipped_steps: steps whose update was skipped (non-finite loss / gradient), over the whole run.
        final_loss / final_parts: mean loss and parts of the last log window (None if all skipped).
        checkpoint: the last checkpoint directory; log_path / curves_path: the outputs.
        best_metric: best value of ``monitor`` (None without one).
        wall_s: seconds spent in this call.
    """

    steps: int
    start_step: int
    skipped_steps: int
    final_loss: float | None
    final_parts: dict[str, float]
    checkpoint: Path | None
    log_path: Path
    curves_path: Path | None
    best_metric: float | None
    wall_s: float


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during :func:`train`; a checkpoint was written at ``step`` (``checkpoint``)."""

    def __init__(self, step: int, checkpoint: Path | None):
        super().__init__(f"training interrupted after step {step}; checkpoint: {checkpoint}")
        self.step = step
        self.checkpoint = checkpoint


@contextmanager
def exporting_weights(model: torch.nn.Module, model_config: Any, path: Path):
    """Around :func:`train`: export ``model``'s weights (+ ``model_config``) to ``path`` when it ends
    (rank 0 only); when it is interrupted, those of the checkpoint it saved, so that an interrupted
    run can be used at once (the exception goes on)."""
    try:
        yield
    except TrainingInterrupted as e:
        if e.checkpoint is not None and is_main_process():
            state = load_checkpoint(e.checkpoint)
            apply_weights(state.model_state, model, strict=True, source=e.checkpoint)
            export_weights(model.cpu(), model_config, path)
            e.args = (f"{e.args[0]}; its weights are exported to {path} (--resume continues the run)",)
        raise
    if is_main_process():  # under torchrun rank 0 writes the weights, as it writes the checkpoints
        export_weights(model.cpu(), model_config, path)


class _BatchesExhausted(Exception):
    """The batch iterator raised StopIteration."""


class _DeferredSignals:
    """Turns SIGINT / SIGTERM into a flag checked between steps (a second SIGINT aborts at once)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.forced = False
        self._old: dict = {}

    def _handler(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            self.forced = True
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("signal %d received: finishing this step, then saving a checkpoint", signum)

    def __enter__(self) -> "_DeferredSignals":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)


def train(model: torch.nn.Module, loss_fn: LossFn, batches: Iterable | Callable, cfg: TrainConfig,
          out_dir: str | Path, config_to_save: Any = None, resume: bool = True, progress: bool = True,
          evaluate: Callable[[torch.nn.Module, int], Mapping[str, float]] | None = None,
          dist_ctx: DistContext | None = None) -> TrainSummary:
    """Train ``model`` in place; write checkpoints, ``log.jsonl`` and curves into ``out_dir``.

    Args:
        model: the module (moved to the run's device here). ``loss_fn`` gets it wrapped
            in DDP under torchrun, so it must call ``model(...)`` (its forward) for the
            gradients to be synchronised; use ``unwrap_model(model)`` for anything else.
        loss_fn: ``loss_fn(model, batch) -> (loss, parts)``: a scalar loss tensor (mean over
            this rank's samples) and a dict of float (or 0-dim tensor) parts to log.
        batches: an iterator of batches, or a callable ``(step, rng)`` / ``(step, rng, shard)``.
        cfg: loop settings. ``config_to_save``: the run's typed config, saved with every
            checkpoint (default: ``cfg``).
        resume: continue from ``out_dir/checkpoints`` when it holds a checkpoint; with
            ``resume=False`` an ``out_dir`` that holds checkpoints is an error.
        progress: tqdm bar (rank 0).
        evaluate: optional ``evaluate(model, step) -> {metric: value}`` run on rank 0 every
            ``eval_every`` steps and at the end (model in eval mode, no grad), logged.
        dist_ctx: a distributed context; default: :func:`init_distributed` from the environment.
    """
    own_ctx = dist_ctx is None
    ctx = init_distributed(cfg.device) if own_ctx else dist_ctx
    try:
        return _Run(model, loss_fn, batches, cfg, Path(out_dir), config_to_save, progress, evaluate, ctx).run(resume)
    finally:
        if own_ctx:
            shutdown_distributed(ctx)


_HELD_FOLDERS: set[Path] = set()  # the run folders whose lock this process holds (run_folder_lock)


@contextmanager
def run_folder_lock(out_dir: str | Path):
    """Hold the lock of a training run's folder (created if needed) for the block: two runs on one folder would
    interleave their data cache, checkpoints and log, so a second one is refused while one runs. Rank 0 only
    (the others write nothing there; if rank 0 is refused, torchrun stops them); re-entrant within a process
    (``train_stage1`` holds it from its data cache on, :func:`train` again inside)."""
    path = Path(out_dir).resolve()
    if not is_main_process() or path in _HELD_FOLDERS:
        yield
        return
    path.mkdir(parents=True, exist_ok=True)
    fd = lock_folder(path, "another dispose train run is writing this folder now", "--out",
                     "wait until it has finished, or train into another --out")
    _HELD_FOLDERS.add(path)
    try:
        yield
    finally:
        _HELD_FOLDERS.discard(path)
        unlock(fd)


class _Run:
    """The state of one :func:`train` call (kept private: train() is the API)."""

    def __init__(self, model, loss_fn, batches, cfg: TrainConfig, out_dir: Path, config_to_save, progress,
                 evaluate, ctx: DistContext):
        self.cfg, self.ctx, self.out_dir, self.loss_fn, self.evaluate = cfg, ctx, out_dir, loss_fn, evaluate
        self.config = config_to_save if config_to_save is not None else cfg
        self.progress = progress
        self.ckpt_dir, self.log_path = out_dir / CHECKPOINT_DIR, out_dir / LOG_FILE
        torch.set_float32_matmul_precision(cfg.matmul_precision)
        self.model = model.to(ctx.device)
        self.optimizer = make_optimizer(self.model.parameters(), cfg.optim)
        self.scheduler = make_scheduler(self.optimizer, cfg.optim, cfg.max_steps)
        self.get_batch = batch_source(batches, cfg.seed, Shard(ctx.rank, ctx.world_size, cfg.batch_size))
        self.skipped = self.consecutive_skips = 0
        self.best: float | None = None
        self.last_saved: int | None = None
        self.last_logged: int | None = None
        self.last_ckpt: Path | None = None
        self.last_record: dict = {}
        self.window = LogWindow()
        self.t0 = time.time()

    # ------------------------------------------------------------------ resume
    def _restore(self, resume: bool) -> int:
        if not resume and list_checkpoints(self.ckpt_dir):
            raise DisposeInputError("the output folder already holds checkpoints", file=self.ckpt_dir,
                                    fix="pass resume=True to continue that run, or choose a new output folder")
        state = load_latest(self.ckpt_dir) if resume else None
        if state is None:  # a new run, or nothing to resume (stopped before its first checkpoint): a fresh log
            if self.ctx.is_main and self.log_path.exists():
                self.log_path.unlink()
            return 0
        apply_weights(state.model_state, self.model, strict=True, source=state.path)
        try:
            self.optimizer.load_state_dict(state.optimizer_state)
            self.scheduler.load_state_dict(state.scheduler_state)
        except (ValueError, KeyError, RuntimeError) as e:
            raise DisposeInputError(f"optimiser state does not fit this model: {e}", file=state.path,
                                    fix="resume with the same model, or start a new output folder") from None
        # the rate of the resumed step from this run's schedule (a --steps that grew re-fits the cosine from here
        # on, as if the run had started with it); unchanged settings give the restored rate itself
        for group, base, factor in zip(self.optimizer.param_groups, self.scheduler.base_lrs, self.scheduler.lr_lambdas):
            group["lr"] = base * factor(state.step)
        restore_rng_state(state.rng_state)
        self.skipped = int(state.extra.get("skipped_steps", 0))
        self.best = state.extra.get("best")
        self.last_saved, self.last_ckpt = state.step, state.path
        if state.config:  # a longer run (max_steps) is the usual reason to resume: not reported
            diff = [k for k, _, _ in changed_keys(state.config, config_to_dict(self.config))
                    if k.rsplit(".", 1)[-1] != "max_steps"]
            if diff:
                logger.warning("resuming %s with a different config (%s differ)", state.path, ", ".join(diff))
        if self.ctx.is_main:
            truncate_log(self.log_path, state.step)
        logger.info("resumed from %s (step %d)", state.path, state.step)
        return state.step

    # ------------------------------------------------------------------ one step
    def _step(self, step: int, net: torch.nn.Module, stop_requested: bool) -> tuple[bool, float, dict, float]:
        """Run optimiser step ``step``; returns (stop agreed, loss, parts, grad norm).

        A skipped step returns NaN loss and no parts, so log windows average updated steps only.
        """
        cfg = self.cfg
        if cfg.reseed_each_step:
            seed_step(cfg.seed, step, self.ctx.rank)
        try:
            batch = self.get_batch(step)
        except StopIteration:
            raise _BatchesExhausted from None
        batch = move_to(batch, self.ctx.device)
        self.optimizer.zero_grad(set_to_none=True)
        loss, parts = self.loss_fn(net, batch)
        loss_value = float(loss.detach())
        parts = {k: float(v.detach()) if isinstance(v, torch.Tensor) else float(v) for k, v in parts.items()}
        flags = torch.tensor([0.0 if math.isfinite(loss_value) else 1.0, 1.0 if stop_requested else 0.0])
        flags = all_reduce_max(flags, self.ctx)
        skip, grad_norm = bool(flags[0] > 0), math.nan
        if not skip:
            loss.backward()
            params = [p for g in self.optimizer.param_groups for p in g["params"]]
            clip = cfg.optim.grad_clip_norm if cfg.optim.grad_clip_norm > 0 else math.inf
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, clip))
            skip = not math.isfinite(grad_norm)
        self.lr = self.optimizer.param_groups[0]["lr"]
        if skip:
            self.optimizer.zero_grad(set_to_none=True)  # never let a bad gradient reach the weights
            self.skipped += 1
            self.consecutive_skips += 1
            logger.warning("step %d: non-finite loss (%s) or gradient norm (%s); update skipped (%d so far)",
                           step, loss_value, grad_norm, self.skipped)
            if self.consecutive_skips >= cfg.max_consecutive_skips:
                raise RuntimeError(f"{self.consecutive_skips} consecutive non-finite steps up to step {step}; "
                                   f"stopping (last checkpoint: {self.last_ckpt})")
        else:
            self.consecutive_skips = 0
            self.optimizer.step()
        with warnings.catch_warnings():  # a skipped first step makes LambdaLR warn about the call order
            warnings.filterwarnings("ignore", message=re.escape("Detected call of `lr_scheduler.step()`"))
            self.scheduler.step()
        if skip:
            return bool(flags[1] > 0), math.nan, {}, math.nan
        return bool(flags[1] > 0), loss_value, parts, grad_norm

    # ------------------------------------------------------------------ outputs
    def _log(self, step: int) -> None:
        if self.last_logged == step:
            return
        self.last_logged = step
        merged = LogWindow.merge(gather_objects(self.window, self.ctx))
        self.window = LogWindow()
        elapsed = time.time() - self.t0
        self.last_record = {"kind": "train", "step": step, **merged, "lr": self.lr,
                            "skipped": self.skipped, "elapsed_s": round(elapsed, 3)}
        if self.ctx.is_main:
            append_record(self.log_path, self.last_record)

    def _save(self, step: int, sync: bool = True) -> None:
        """Checkpoint ``step`` (rank 0), then wait for all ranks unless ``sync`` is False."""
        if self.last_saved == step:
            return
        if self.ctx.is_main:
            extra = {"skipped_steps": self.skipped, "best": self.best, "train_config": config_to_dict(self.cfg)}
            self.last_ckpt = save_checkpoint(self.ckpt_dir, step, self.model, self.optimizer, self.scheduler,
                                             self.config, extra, keep_last=self.cfg.keep_last,
                                             rng_state=capture_rng_state())
            self._plot()
        self.last_saved = step
        if sync:
            barrier(self.ctx)
            self.last_ckpt = self.ckpt_dir / checkpoint_name(step)  # also on ranks that did not write it

    def _plot(self) -> Path | None:
        if not (self.cfg.plot_curves and self.ctx.is_main and self.log_path.exists()):
            return None
        try:
            return plot_loss_curves(self.log_path, self.out_dir / CURVES_FILE)
        except Exception as e:  # a plotting problem must never stop training
            logger.warning("could not plot loss curves: %s", e)
            return None

    def _eval(self, step: int) -> None:
        if self.ctx.is_main:
            inner = unwrap_model(self.model)
            inner.eval()
            with torch.no_grad():
                metrics = {k: float(v) for k, v in self.evaluate(inner, step).items()}
            inner.train()
            append_record(self.log_path, {"kind": "eval", "step": step, "metrics": metrics})
            if self.cfg.monitor:
                if self.cfg.monitor not in metrics:
                    raise DisposeInputError(f"monitored metric {self.cfg.monitor!r} not returned by evaluate",
                                            field="train.monitor", fix=f"use one of {sorted(metrics)}")
                value = metrics[self.cfg.monitor]
                better = self.best is None or (value > self.best if self.cfg.monitor_mode == "max"
                                               else value < self.best)
                if better:
                    self.best = value
                    export_weights(inner, self.config, self.out_dir / BEST_DIR / "model.safetensors")
        barrier(self.ctx)

    # ------------------------------------------------------------------ main loop
    def run(self, resume: bool) -> TrainSummary:
        """:meth:`_run` holding the output folder's lock (:func:`run_folder_lock`), after removing what a save
        killed mid-write left in ``checkpoints/``."""
        with run_folder_lock(self.out_dir):
            if self.ctx.is_main:
                remove_stale_temporaries(self.ckpt_dir, re.escape(LATEST_FILE), checkpoint_folders=True)
            return self._run(resume)

    def _run(self, resume: bool) -> TrainSummary:
        from tqdm.auto import tqdm
        cfg = self.cfg
        start = step = self._restore(resume)
        self.last_logged = start
        self.lr = self.optimizer.param_groups[0]["lr"]
        self.model.train()
        net = wrap_model(self.model, self.ctx, cfg.find_unused_parameters, cfg.sync_batchnorm)
        bar = tqdm(total=cfg.max_steps, initial=start, desc="train", dynamic_ncols=True,
                   disable=not (self.progress and self.ctx.is_main))
        signals = _DeferredSignals()
        try:
            with signals:
                while step < cfg.max_steps:
                    try:
                        stop, loss, parts, gnorm = self._step(step, net, signals.requested)
                    except _BatchesExhausted:
                        logger.warning("the batch iterator ran out after %d steps; stopping", step)
                        break
                    step += 1
                    self.window.add(loss, parts, gnorm)
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4g}", refresh=False)
                    if step % cfg.log_every == 0 or step == cfg.max_steps:
                        self._log(step)
                    if self.evaluate is not None and ((cfg.eval_every and step % cfg.eval_every == 0)
                                                      or step == cfg.max_steps):
                        bar.set_postfix(loss=f"{loss:.4g}", status="validating", refresh=True)  # may take a while
                        self._eval(step)
                        bar.set_postfix(loss=f"{loss:.4g}", refresh=True)
                    if step % cfg.ckpt_every == 0 or step == cfg.max_steps:
                        self._save(step)
                    if stop or (not self.ctx.is_distributed and signals.requested):
                        self._log(step)
                        self._save(step)
                        raise TrainingInterrupted(step, self.last_ckpt)
            self._log(step)
            self._save(step)
        except TrainingInterrupted:
            raise
        except KeyboardInterrupt:
            # Raised inside user code (batch / loss function), where the state is still that of
            # ``step`` completed steps; a forced second Ctrl-C may land mid-update: no save then.
            if not signals.forced:
                self._save(step, sync=False)
            raise TrainingInterrupted(step, self.last_ckpt) from None
        finally:
            bar.close()
        curves = self._plot()
        rec = self.last_record
        return TrainSummary(steps=step, start_step=start, skipped_steps=self.skipped, final_loss=rec.get("loss"),
                            final_parts=dict(rec.get("parts", {})), checkpoint=self.last_ckpt,
                            log_path=self.log_path, curves_path=curves, best_metric=self.best,
                            wall_s=time.time() - self.t0)
