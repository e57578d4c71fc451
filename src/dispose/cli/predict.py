"""``dispose predict``: 3D poses for every frame of a user's calibrated data."""
from __future__ import annotations

import gc
import sys
from contextlib import ExitStack, contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np

from dispose import __version__
from dispose.assignment.candidates import HIPS, SHOULDERS, detection_roots
from dispose.checks import check_integer
from dispose.configio import config_to_dict
from dispose.cli.common import (camera_names, code_digest, check_output_dir, check_output_file, check_positive,
                                checkpoint_identity, parse_image_size, parse_range)
from dispose.data.calibration import calibration_stats
from dispose.data.frame_gaps import gaps_note, with_unmentioned_frames
from dispose.data.recording import recording_cameras
from dispose.data.skeletons import PANOPTIC15
from dispose.data.user_detections import (check_first_frame, detect_layout, detection_file_stats, load_user_frames,
                                          no_frames_in_range, range_coverage_note)
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.pipeline.methods import PREDICTION_MIN_VISIBLE_JOINTS, SHIPPED, PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.output import as_written
from dispose.pipeline.resumable import PredictionInterrupted, ResumableRun
from dispose.pipeline.run import assign_tracks, run_spec, warn_about_result

DEFAULT_MAX_FIGURES = 10  # ours: --figures without --max-figures
ROOTLESS_WARN_SHARE = 0.1  # ours: warn when more detections than this cannot be rooted (Shelf: 8.8 %)


def warn_rootless(frames, method: str) -> None:
    """Warn when many detections have no root estimate (no mid-hip, no hips, not one hip with both
    shoulders): the root-based methods (Stage I, COMPOSE) cannot place them; MvPose uses every joint."""
    if method.startswith("mvpose"):
        return
    total = rootless = 0
    for f in frames:
        for v in f.views:
            poses = np.asarray(v.poses, dtype=np.float64)
            if len(poses):
                total += len(poses)
                rootless += int((detection_roots(poses, PANOPTIC15.root, HIPS, SHOULDERS)[:, 2] <= 0).sum())
    if total and rootless > ROOTLESS_WARN_SHARE * total:
        print(f"dispose predict: warning: {rootless} of {total} detections ({100 * rootless / total:.0f} %) have "
              f"no mid-hip, no hip and not one hip with both shoulders: --method {method} roots people at the "
              "mid-hip and cannot associate them (they join a person found in other views, but people whose hips "
              "are hidden in all views but one are missed); "
              "--method mvpose (or mvpose+stage2) uses every joint", file=sys.stderr)


def _model_identity(checkpoint: str | None) -> object:
    """How a run's settings name a checkpoint flag: None (the shipped one) or its path and files' stats
    (:func:`~dispose.cli.common.checkpoint_identity`; None, not "shipped", as runs saved before it)."""
    identity = checkpoint_identity(checkpoint)
    return None if identity == SHIPPED else identity


# the flag behind each setting of run_settings (named when a resume differs)
SETTING_FLAGS = {"dispose": "--out", "code": "--out", "calibration": "--calibration",
                 "calibration_file": "--calibration", "detections": "--detections", "detection_files": "--detections",
                 "checkpoint": "--checkpoint", "stage2_checkpoint": "--stage2-checkpoint", "precision": "--precision",
                 "min_score": "--min-score", "cameras": "--cameras", "setup": "--setup", "image_size": "--image-size",
                 "first_frame": "--first-frame", "keep_implausible": "--keep-implausible", "min_joints": "--min-joints"}

def run_settings(args, cams: Cameras, view_ids: list[int] | None) -> dict:
    """Everything of a predict run that changes its predictions, in a canonical form (a resume must
    have the same): the dispose version and a digest of its code and shipped checkpoints, the input
    files (the calibration and the detection files the reader uses: sizes and modification times),
    the checkpoints, the cameras used and the flags; not the frame range, workers or batch size (each
    frame is predicted the same way)."""
    calibration, detections = Path(args.calibration).resolve(), Path(args.detections).resolve()
    size = parse_image_size(args.image_size)
    return {"dispose": __version__, "code": code_digest(), "calibration": str(calibration),
            "calibration_file": calibration_stats(calibration, calibration.name), "detections": str(detections),
            "detection_files": detection_file_stats(detections, cams, view_ids),
            "checkpoint": _model_identity(args.checkpoint), "stage2_checkpoint": _model_identity(args.stage2_checkpoint),
            "precision": args.precision, "min_score": args.min_score, "cameras": list(cams.names),
            "setup": args.setup, "image_size": list(size) if size else None, "first_frame": args.first_frame,
            "keep_implausible": bool(getattr(args, "keep_implausible", False)),
            "min_joints": _effective_min_joints(args)}


def _effective_min_joints(args) -> int:
    """The triangulated joints a person needs: ``--min-joints``, else the default."""
    given = getattr(args, "min_joints", None)
    return PREDICTION_MIN_VISIBLE_JOINTS if given is None else given


def pipeline_config(args) -> PipelineConfig:
    """The pipeline settings of ``--precision``, ``--keep-implausible`` and ``--min-joints``."""
    cfg = PipelineConfig(stage1_precision=args.precision, drop_implausible=not args.keep_implausible)
    if args.min_joints is None:
        return cfg
    joints = len(PANOPTIC15.joints)
    check_integer(args.min_joints, "--min-joints", 1, joints,
                  f"use a number of joints from 1 to {joints} (default {PREDICTION_MIN_VISIBLE_JOINTS})")
    return replace(cfg, anatomy=replace(cfg.anatomy, min_visible_joints=args.min_joints))


def _predict(spec: MethodSpec, todo: list, args, run: ResumableRun, total: int):
    """Predict ``todo``, handing every finished chunk to ``run`` (saved in parts as it goes); on Ctrl-C
    or SIGTERM the frames done are saved and :class:`PredictionInterrupted` says how to continue."""
    if not todo:
        return [], None
    try:
        preds, timing = run_spec(spec, todo, args.workers, desc=args.method, batch_frames=args.batch_frames,
                                 on_chunk=run.add, check_result=False)  # run() checks all frames, saved ones too
    except KeyboardInterrupt:
        run.flush()  # the run's context then keeps the saved parts (or removes the folder if none)
        raise PredictionInterrupted(run.saved, total, run.folder, run.unsaved) from None
    return preds, timing


@contextmanager
def _gc_paused():
    """No cyclic garbage collection inside: reading the detections and writing the predictions make millions of
    lists and dicts (none of them in a cycle), and a collection every few thousand of them goes over all
    (a fifth to a third of those steps' time on a 10k-frame recording)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _in_frame_order(frames: list, preds: list) -> list:
    by_frame = {p.frame: p for p in preds}
    return [by_frame[f.index] for f in frames]


def run(args) -> int:
    check_positive(args.workers, "--workers", "the number of workers")
    check_positive(args.batch_frames, "--batch-frames", "the batch size")
    out = check_output_file(args.out, "--out", inputs=(args.calibration, args.detections))
    figures = check_output_dir(args.figures, "--figures", inputs=(args.calibration, args.detections)) \
        if args.figures else None
    if args.max_figures is not None and figures is None:
        raise DisposeInputError("--max-figures needs --figures", field="--max-figures",
                                fix="add --figures DIR, or drop --max-figures")
    max_figures = check_positive(args.max_figures if args.max_figures is not None else DEFAULT_MAX_FIGURES,
                                 "--max-figures", "the number of figures")
    spec = MethodSpec(args.method, pipeline_config(args), args.checkpoint,
                      args.stage2_checkpoint).check()  # before reading the data
    size = parse_image_size(args.image_size)
    reading = (args.calibration, size or (), args.setup or "", camera_names(args.cameras))
    cams, view_ids, sizes_known = recording_cameras(*reading)  # quiet about an estimated size: BODY25 refuses it
    size_estimated = not sizes_known
    layout = detect_layout(Path(args.detections), cams, view_ids)
    check_first_frame(args.first_frame, layout, args.detections)
    if size_estimated and layout == "body25":
        raise DisposeInputError("BODY25 files store coordinates divided by the image size, which this calibration "
                                "does not give", file=args.calibration, field="--image-size",
                                fix="pass the cameras' real image size, e.g. --image-size 1032x776 for Shelf")
    if size_estimated:  # other layouts run with the estimate: the reader's warning says so
        recording_cameras(*reading, quiet_estimate=False)
    span = parse_range(args.frames)
    # the saved settings of an interrupted run are checked before the detections are read (they name the
    # files, not their frames): a refused resume comes at once, not after minutes of reading; with --no-resume
    # the saved frames are deleted only once the detections are read (a failed reading keeps them)
    with ExitStack() as stack:
        def open_run() -> ResumableRun:
            return stack.enter_context(ResumableRun.open(out, args.method, run_settings(args, cams, view_ids),
                                                         resume=not args.no_resume, flags=SETTING_FLAGS))
        run = None if args.no_resume else open_run()
        print(f"reading the detections of {cams.num_views} cameras from {args.detections} ...", file=sys.stderr,
              flush=True)
        with _gc_paused():
            frames = load_user_frames(args.detections, cams, layout, min_score=args.min_score,
                                      first_frame=args.first_frame, view_ids=view_ids, index_range=span)
        if span is not None and not frames:
            held = load_user_frames(args.detections, cams, layout, first_frame=args.first_frame, view_ids=view_ids)
            raise no_frames_in_range(args.frames, held, args.detections, layout)
        note = range_coverage_note(frames, span, args.frames, layout, args.first_frame)
        if note:
            print(note)
        if not any(len(v.poses) for f in frames for v in f.views):  # no frame, or frames of empty views only
            unfiltered = args.min_score > 0 and any(
                len(v.poses) for f in load_user_frames(args.detections, cams, layout, first_frame=args.first_frame,
                                                       view_ids=view_ids, index_range=span) for v in f.views)
            what = (f"no detection in {args.detections} reaches --min-score {args.min_score:g} (lower it)" if unfiltered
                    else f"{args.detections} holds no detections for any frame")
            print(f"dispose predict: warning: {what}; the output will be empty", file=sys.stderr)
        in_files = {f.index for f in frames}  # the frames some file mentions: the checks and figures look at these
        frames, gaps = with_unmentioned_frames(frames)  # a frame in no file (nobody detected) gets an entry too
        mentioned = [f for f in frames if f.index in in_files]
        note = gaps_note(gaps, len(mentioned))
        if note:
            print(note)
        print(f"{len(frames)} frames, {cams.num_views} cameras ({', '.join(cams.names)}), method {args.method}")
        warn_rootless(mentioned, args.method)
        run = run or open_run()
        todo = run.todo(frames)
        if len(todo) < len(frames):
            print(f"resuming: {len(frames) - len(todo)} of {len(frames)} frames were saved by an interrupted run "
                  f"({run.folder}); predicting the other {len(todo)} (--no-resume starts over)")
        preds, timing = _predict(spec, todo, args, run, len(frames))
        print(f"tracking the people of {len(frames)} frames and writing {out} ...", file=sys.stderr, flush=True)
        preds = _in_frame_order(frames, preds + run.saved_predictions(frames, exclude=preds))
        warn_about_result(mentioned, [p for p in preds if p.frame in in_files])
        with _gc_paused():
            # tracked as written (saved frames were read back rounded): a resumed run gets an uninterrupted one's ids
            tracks = {p.frame: p.track for p in assign_tracks(as_written(preds))}
            preds = [replace(p, track=tracks[p.frame]) for p in preds]
            kept = run.finish(out, frames, tracks=tracks,
                              extra_settings={"pipeline_config": config_to_dict(spec.cfg)})
    people = sum(p.poses.shape[0] for p in preds)
    num_tracks = len({int(t) for p in preds for t in p.track})
    speed = f" ({timing.ms_per_frame:.1f} ms per frame)" if todo else ""
    print(f"wrote {out}: {people} people in {len(preds)} frames, {num_tracks} track{'' if num_tracks == 1 else 's'}"
          f"{speed}")
    if kept:
        print(f"kept {run.folder}: it holds {kept} saved frames outside --frames {args.frames}, which a later run "
              "of this command over them will use (delete the folder if you do not need them)")
    if figures is not None:
        from dispose.pipeline.visualize import plot_frames
        paths = plot_frames(mentioned, [p for p in preds if p.frame in in_files], figures, max_figures)
        print(f"wrote {len(paths)} figure{'' if len(paths) == 1 else 's'} to {figures} (3D skeletons and their "
              "reprojection over each camera's detections)")
    return 0
