"""``dispose train stage1|stage2|all``: self-supervised training (docs/training.md).

The run config comes from :mod:`dispose.cli.train_config`; every check runs before any stage
trains, so that ``train all`` never fails after a finished Stage I.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from dispose.cli.train_config import check_flags, check_stage2_flags, stage1_config, stage2_config
from dispose.data.recording import TO_THE_END
from dispose.errors import DisposeInputError


def has_checkpoints(out: Path) -> bool:
    """True when the run folder ``out`` holds a checkpoint."""
    from dispose.training.checkpoint import list_checkpoints
    from dispose.training.loop import CHECKPOINT_DIR
    return bool(list_checkpoints(out / CHECKPOINT_DIR))


def check_out(out: Path, resume: bool) -> None:
    """A run folder with checkpoints needs ``--resume`` (checked before any data is generated); a
    ``--resume`` of a folder without one says that it starts a new run (a mistyped ``--out``)."""
    if not resume and has_checkpoints(out):
        raise DisposeInputError("the run folder already holds checkpoints", file=out, field="--out",
                                fix="pass --resume to continue that run (with the stage that made it), or use "
                                    "another --out")
    if resume and not has_checkpoints(out):
        what = "does not exist" if not out.exists() else "holds no checkpoint"
        print(f"--resume: {out} {what}, so there is nothing to resume: starting a new run there")


def trained_text(summary) -> str:
    """What a run did: ``trained N steps``, after a resume ``trained N new steps (M in total)``."""
    if summary.start_step == 0:
        return f"trained {summary.steps} step{'' if summary.steps == 1 else 's'}"
    new = summary.steps - summary.start_step
    if new == 0:
        n = summary.steps
        return (f"already trained: the run has its {n} step{'' if n == 1 else 's'} (to train it longer, resume it with "
                f"a --steps above {n})")
    return f"trained {new} new step{'' if new == 1 else 's'} ({summary.steps} in total)"


def print_init(cfg, out: Path, args) -> None:
    """Say where the weights start: the ``--init`` checkpoint for a new run (a resumed one continues)."""
    if cfg.init_weights and not (args.resume and has_checkpoints(out)):
        print(f"fine-tuning from {cfg.init_weights} (its model config replaces the run's)")


def loss_text(summary) -> str:
    """``; final loss X`` (nothing when the run trained no step)."""
    return "" if summary.final_loss is None else f"; final loss {summary.final_loss:.4g} (mean of the last log window)"


def labels_text(recording, solver: str) -> str:
    """Where a recording's pseudo-labels come from: the stored folder (and its solver) or ``solver``."""
    if not recording.pseudo_labels:
        return f"pseudo labels from {solver}"
    from dispose.training.recorded_labels import labels_solver, read_recording_labels
    made_by = labels_solver(read_recording_labels(recording))
    return f"stored pseudo labels from {recording.pseudo_labels} (made by {made_by})"


def recording_text(recording, frames, solver: str, synthetic_cap: int | None = None) -> str:
    """What a run on a recording trains on: the files, the range, the ``frames`` it keeps, the
    labels and the synthetic mix (Stage I: a frame count, at most ``synthetic_cap``; Stage II: a
    draw probability; its synthetic frames are labelled by ``solver``)."""
    from dispose.data.recording import synthetic_count
    start, stop = recording.frames
    span = "" if (start, stop) == (0, TO_THE_END) else f"--frames {start}:{stop if stop != TO_THE_END else 'end'}, "
    share = recording.synthetic_share
    if share == 0:
        mix = ""
    elif synthetic_cap is None:
        mix = f", a synthetic frame in {100 * share:g} % of the draws"
    else:
        mix = f", plus {min(synthetic_count(len(frames), share), synthetic_cap)} synthetic frames"
    return (f"training on the recording {recording.detections} ({recording.calibration}): {span}"
            f"{len(frames)} frame{'' if len(frames) == 1 else 's'} ({frames[0].index}..{frames[-1].index}){mix}, "
            f"{labels_text(recording, solver)}")


@contextmanager
def _said_what_was_kept(stage: str, out: Path):
    """A Ctrl-C outside the training loop (which says itself where it saved), e.g. while a stage makes its
    training data: the message says whether ``out`` holds checkpoints to resume from."""
    from dispose.training.loop import TrainingInterrupted
    try:
        yield
    except KeyboardInterrupt as e:
        if isinstance(e, TrainingInterrupted):
            raise
        kept = (f"its checkpoints in {out} are kept: add --resume to continue" if has_checkpoints(out)
                else f"before its first checkpoint, nothing was saved in {out}: the same command starts it again")
        raise KeyboardInterrupt(f"{stage} stopped {kept}") from None


def _run_stage1(args, out: Path, cfg, frames) -> None:
    """Train Stage I with the run config ``cfg``; ``frames``: its recording's frames (None: synthetic)."""
    from dispose.training.stage1 import EXPORT_NAME, train_stage1
    if cfg.data.labels == "oracle":
        print("ABLATION: training on the simulator's true correspondences (--oracle-labels)")
    if frames is not None:
        print(recording_text(cfg.data.recording, frames, cfg.data.pseudo_solver, cfg.data.cache_frames)
              + "; validation on synthetic frames")
    print_init(cfg, out, args)
    with _said_what_was_kept("stage1", out):
        summary = train_stage1(cfg, out, resume=bool(args.resume), recorded=frames)
    print(f"stage1: {trained_text(summary)} ({summary.wall_s:.0f} s){loss_text(summary)}; "
          f"best val_correct_edge_rate {summary.best_metric}")
    print(f"weights: {out / EXPORT_NAME}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def stage2_roots(cfg, stage1_run: Path | None):
    """(cfg with the Stage I weights recorded, roots callable) for ``root_source: stage1``, else (cfg, None)."""
    if cfg.root_source != "stage1":
        return cfg, None
    from dispose.pipeline.learned import resolve_checkpoint, stage1_roots_fn
    source = stage1_run if stage1_run is not None else (cfg.stage1_checkpoint or None)
    weights, _ = resolve_checkpoint(source, flag="stage1_checkpoint")
    return replace(cfg, stage1_checkpoint=str(weights.resolve())), stage1_roots_fn(weights)


def check_stage2_data(cfg, frames) -> None:
    """``train all`` on a recording (``frames``): one Stage II sample must be possible before Stage I trains."""
    import numpy as np
    from dispose.training.stage2 import PseudoLabelSource
    try:
        PseudoLabelSource(cfg, frames).sample(np.random.default_rng(0))
    except DisposeInputError as e:
        raise DisposeInputError(f"Stage II could not use this recording: {e}", field="--detections",
                                fix="train the stages separately (`train stage2 --config` can lower "
                                    "data.min_person_joints), or use a recording with more people seen") from None


def check_stage2_bank(cfg, frames) -> None:
    """``train all``: Stage II's synthetic scenes (all of them without a recording, ``synthetic_share`` of them
    with one) take poses from the Panoptic ground truth unless ``data.pose_source`` is "procedural": the files
    must be there before Stage I trains (else Stage II failed only after it)."""
    from dispose.training.stage2 import bank_files
    synthetic = frames is None or cfg.data.recording.synthetic_share > 0
    if synthetic and cfg.data.pose_source != "procedural":
        bank_files(cfg.data)


def _run_stage2(args, out: Path, cfg, frames, stage1_run: Path | None = None) -> None:
    """Train Stage II with the run config ``cfg``; ``frames``: its recording's frames (None: synthetic);
    ``stage1_run``: the Stage I that ``train all`` just trained (its roots for ``root_source: stage1``)."""
    from dispose.training.stage2 import EXPORTED_WEIGHTS, solver_name, train_stage2
    if frames is not None:
        print(recording_text(cfg.data.recording, frames, solver_name(cfg.data.solver)))
    print_init(cfg, out, args)
    cfg, roots = stage2_roots(cfg, stage1_run)
    if roots is not None:
        print(f"Stage II roots from Stage I ({cfg.stage1_checkpoint})")
    with _said_what_was_kept("stage2", out):
        summary = train_stage2(out, cfg, resume=bool(args.resume), frames=frames, stage1_roots=roots)
    print(f"stage2: {trained_text(summary)} ({summary.wall_s:.0f} s){loss_text(summary)}")
    print(f"weights: {out / EXPORTED_WEIGHTS}  curves: {summary.curves_path}  checkpoints: {summary.checkpoint}")


def run(args) -> int:
    out = Path(args.out)
    if args.stage == "all" and args.config is not None:
        raise DisposeInputError("--config holds one stage's config", field="--config",
                                fix="train the stages separately to give each its own config")
    check_flags(args)
    if args.stage in ("stage2", "all"):
        check_stage2_flags(args)
    if args.stage == "all" and has_checkpoints(out):
        raise DisposeInputError("this is a one-stage run folder (it holds checkpoints itself); `train all` writes "
                                "DIR/stage1 and DIR/stage2", file=out, field="--out",
                                fix="resume it with the stage that made it (`dispose train stage1|stage2 --resume`), "
                                    "or give `train all` another --out")
    outs = {"stage1": out / "stage1", "stage2": out / "stage2"} if args.stage == "all" else {args.stage: out}
    for folder in outs.values():
        check_out(folder, bool(args.resume))
    configs = {"stage1": stage1_config, "stage2": stage2_config}
    built = {stage: configs[stage](args, folder) for stage, folder in outs.items()}  # all config errors first
    if args.stage == "all" and not has_checkpoints(outs["stage2"]):
        # a resumed `train all` whose Stage II never saved: it trains on Stage I's (saved) recording
        rec = built["stage1"].data.recording
        built["stage2"] = replace(built["stage2"], data=replace(built["stage2"].data, recording=rec))
    frames = recorded_frames(built)
    if args.stage == "all" and not has_checkpoints(outs["stage2"]):  # Stage II's data, before Stage I trains
        check_stage2_bank(built["stage2"], frames["stage2"])
        if frames["stage2"] is not None:
            check_stage2_data(built["stage2"], frames["stage2"])
    if "stage1" in outs:
        _run_stage1(args, outs["stage1"], built["stage1"], frames["stage1"])
    if "stage2" in outs:
        _run_stage2(args, outs["stage2"], built["stage2"], frames["stage2"], outs.get("stage1"))
    return 0


def recorded_frames(built: dict) -> dict:
    """stage -> the frames of its run config's recording (None: synthetic scenes), each distinct
    recording loaded once (`train all` shares one between the stages)."""
    from dispose.training.recorded_labels import load_labelled_recording
    loaded: dict = {}
    out = {}
    for stage, cfg in built.items():
        rec = cfg.data.recording
        if rec.enabled and rec not in loaded:
            loaded[rec] = load_labelled_recording(rec)
        out[stage] = loaded[rec] if rec.enabled else None
    return out
