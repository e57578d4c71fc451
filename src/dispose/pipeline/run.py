"""Running a method over frames, with progress, and scoring the result."""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from dispose.data.duplicates import DuplicateConfig, duplicate_mask
from dispose.data.frames import Frame
from dispose.data.recording import evenly_spaced
from dispose.data.user_detections import (calibration_hints, check_detection_ranges, poorly_used_cameras,
                                          unused_cameras_text)
from dispose.errors import DisposeInputError, user_stacklevel
from dispose.evaluation import (AssociationEvaluator, AssociationResult, DualPcpEvaluator, PcpBothResult,
                                PoseEvalResult, PoseEvaluator, RootEvalResult, RootEvaluator)
from dispose.evaluation.identity_metrics import IdentityResult, identity_metrics
from dispose.evaluation.joints14 import PANOPTIC15_TO_14_LIMBS
from dispose.evaluation.pose_metrics import pose_distance_matrix
from dispose.pipeline.camera_agreement import warn_disagreeing_cameras
from dispose.pipeline.handedness import warn_if_mirrored
from dispose.pipeline.methods import PREDICTION_MIN_VISIBLE_JOINTS, Method
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.parallel import DEFAULT_BATCH_FRAMES, ChunkSink, MethodSpec, ParallelRunner, predict_frames
from dispose.solvers.pose_triangulation import PoseTriangulationConfig
from dispose.solvers.tracking import TrackingConfig, track_people


@dataclass(frozen=True)
class RunTiming:
    """Wall-clock of a run: total seconds and frames."""

    seconds: float
    frames: int

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.seconds / max(self.frames, 1)


IN_MEMORY = "in-memory detections"  # how the range warnings name frames built in Python (empty Frame.meta)


def _sequence_of(items, kind: type, name: str, example: str) -> list:
    """``items`` as a list, refusing one ``kind`` object given where a sequence of them is expected."""
    if isinstance(items, kind):
        raise DisposeInputError(f"{name} must be a sequence of {kind.__name__}, got one {kind.__name__}", field=name,
                                fix=f"pass a list, e.g. {example}")
    return list(items)


def check_in_memory_inputs(frames: Sequence[Frame]) -> None:
    """The file readers' range warnings (normalised coordinates, points far outside the image,
    percentage scores; :func:`~dispose.data.user_detections.check_detection_ranges`) for frames built
    in Python, which no reader checked (their ``meta`` is empty), once per camera rig."""
    frames = _sequence_of(frames, Frame, "frames", "check_in_memory_inputs([frame])")
    rigs: dict[tuple, list[Frame]] = {}
    for f in frames:  # a frame whose views do not match its cameras is left to the method's clear error
        if not f.meta and len(f.views) == f.cameras.num_views:
            # cameras rebuilt per frame are one rig; rigs of the default names "0".."V-1" differ in their sizes
            key = (tuple(f.cameras.names), tuple(f.cameras.image_size.reshape(-1).tolist()))
            rigs.setdefault(key, []).append(f)
    for group in rigs.values():
        check_detection_ranges(group, group[0].cameras, IN_MEMORY, stacklevel=4)


def frames_seen_twice(frames: Sequence[Frame]) -> int:
    """How many of ``frames`` have detections in two or more cameras."""
    return sum(sum(len(v.poses) > 0 for v in f.views) >= 2 for f in frames)


def nobody_found_text(seen: int, hint: str = "") -> str:
    """The warning when no person was found in frames of which ``seen`` have detections in two or more
    cameras (the usual sign of a calibration that does not fit the detections); ``hint``: the scale
    check's sentence (:func:`~dispose.data.user_detections.scale_hint`) or ""."""
    return (f"no person found, although {seen} frames have detections in two or more cameras: check that the "
            "calibration fits the detections (camera order and names, world-to-camera R and t, t in millimetres, "
            f"image size) and the minimum detection score{hint}; in a scene that nobody was in, false detections "
            "look the same")


def warn_if_nobody_found(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """Warn (:func:`nobody_found_text`) when no frame has a person although some have detections in two
    or more cameras."""
    seen = frames_seen_twice(frames)
    if seen and not any(p.poses.shape[0] for p in preds):
        warnings.warn(nobody_found_text(seen, calibration_hints(frames)), stacklevel=user_stacklevel())


# ours (warn_if_few_people_found): a run warns when it found fewer than FEW_PEOPLE_RATIO of the people
# that its detections suggest (per frame seen by two or more cameras, the second-largest count of
# detections with FEW_PEOPLE_MIN_JOINTS joints over its cameras), from FEW_PEOPLE_MIN_EXPECTED on.
# Measured (docs/results.md, "Too few people found: a calibration check"): fitting rigs 0.98-1.01
# (Shelf, Panoptic, synthetic); BODY25 read with a wrong --image-size 0.00-0.43; a camera centre given
# as t 0.00 on Shelf, 0.05 on a hand-made Panoptic rig. Cameras that see different people (little
# overlap) can fall below it too: the text says so.
FEW_PEOPLE_RATIO = 0.5
FEW_PEOPLE_MIN_EXPECTED = 20
FEW_PEOPLE_MIN_JOINTS = 6
FEW_PEOPLE_MAX_FRAMES = 1000  # frames examined at most (evenly spaced over the run), as MISFIT_MAX_FRAMES


def expected_people(frames: Sequence[Frame], duplicates: DuplicateConfig = DuplicateConfig()) -> int:
    """How many people the detections suggest: over the frames that two or more cameras see, the
    second-largest number of detections (with :data:`FEW_PEOPLE_MIN_JOINTS` joints, duplicates of one
    person not counted: :func:`~dispose.data.duplicates.duplicate_mask`) of a camera."""
    total = 0
    for f in frames:
        counts = []
        for v in f.views:
            poses = np.asarray(v.poses)
            full = (poses[..., 2] > 0).sum(-1) >= FEW_PEOPLE_MIN_JOINTS if len(poses) else np.zeros(0, bool)
            if full.any() and duplicates.enabled:
                full &= ~duplicate_mask(poses, duplicates)
            counts.append(int(full.sum()))
        counts.sort(reverse=True)
        total += counts[1] if len(counts) > 1 else 0
    return total


def few_people_text(expected: int, found: int, hint: str = "") -> str | None:
    """The warning when ``found`` people (> 0) are far fewer than the ``expected`` ones
    (:func:`expected_people`), else None; ``hint`` as :func:`nobody_found_text`."""
    if found == 0 or expected < FEW_PEOPLE_MIN_EXPECTED or found >= FEW_PEOPLE_RATIO * expected:
        return None
    return (f"only {found} people found, although the detections suggest about {expected} (per frame, the "
            "second-largest number of people one camera detects): check that the calibration fits the detections "
            "(camera order and names, world-to-camera R and t: t = -R C, not the camera centre C; t in "
            "millimetres; image size, for BODY25 files --image-size) and that the cameras see the same people; "
            "people seen only in part (cut by the image edges, behind a bench) are removed below the minimum of "
            f"triangulated joints (predict --min-joints, default {PREDICTION_MIN_VISIBLE_JOINTS}), joints scored "
            f"below the triangulation's threshold (default {PoseTriangulationConfig.confidence_threshold:g}) are "
            f"not triangulated, and false detections are counted in the estimate{hint}")


def warn_few_people(frames: Sequence[Frame], found: int, scale_frames: Sequence[Frame] | None = None) -> None:
    """Warn (:func:`few_people_text`) when ``found`` people are far fewer than ``frames``' detections suggest;
    the scale hint measures ``scale_frames`` (default ``frames``), only then (it triangulates)."""
    expected = expected_people(frames)
    if few_people_text(expected, found) is not None:
        hint = calibration_hints(frames if scale_frames is None else scale_frames)
        warnings.warn(few_people_text(expected, found, hint), stacklevel=user_stacklevel())


def warn_if_few_people_found(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """:func:`warn_few_people` over at most :data:`FEW_PEOPLE_MAX_FRAMES` frames evenly spaced over the run."""
    picked = evenly_spaced(min(len(frames), len(preds)), FEW_PEOPLE_MAX_FRAMES)
    warn_few_people([frames[k] for k in picked], sum(int(preds[k].poses.shape[0]) for k in picked), frames)


def unused_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> list[tuple[str, int, int, float]]:
    """The cameras whose detections people use much less than the other cameras'
    (:func:`~dispose.data.user_detections.poorly_used_cameras`), counted over the frames where at
    least one person was found (predictions without ``edges`` or ``detections`` are not counted).
    Cameras are told apart by name within each rig (frames with the same camera names)."""
    counts: dict[tuple[str, ...], np.ndarray] = {}
    for f, p in zip(frames, preds):
        used = p.views_used()
        if not p.poses.shape[0] or used is None or used.shape[1] != f.num_views:
            continue
        c = counts.setdefault(tuple(f.cameras.names), np.zeros((4, f.num_views), np.int64))
        n = np.array([len(v.poses) for v in f.views])
        c += np.stack([(used >= 0).sum(0), n, n > 0, np.where(n > 0, p.poses.shape[0], 0)])
    return [bad for names, c in counts.items() for bad in poorly_used_cameras(names, *c)]


def warn_unused_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """Warn about the cameras of :func:`unused_cameras`: their calibration or detection file does not
    fit the other cameras', so the people were found without them."""
    bad = unused_cameras(frames, preds)
    if bad:
        warnings.warn(unused_cameras_text(bad), stacklevel=user_stacklevel())


# ours (warn_misfit_cameras): a camera whose used detections lie, in the median over the run, more than
# MISFIT_RATIO times as far from the people's reprojection as the other cameras' (median) and more than
# MISFIT_MIN_PX px, over at least MISFIT_MIN_DETECTIONS detections, has a calibration that does not fit
# (e.g. its distortion left out); detections count with MISFIT_MIN_JOINTS confident joints (score >= 0.3)
MISFIT_RATIO = 3.0
MISFIT_MIN_PX = 3.0
MISFIT_MIN_DETECTIONS = 10
MISFIT_MIN_JOINTS = 3
MISFIT_MIN_SCORE = 0.3
MISFIT_MAX_FRAMES = 1000  # frames examined at most (evenly spaced over the run): the check stays well under a second


def camera_reprojection_errors(frames: Sequence[Frame], preds: Sequence[FramePrediction]
                               ) -> dict[tuple[str, ...], list[list[float]]]:
    """Per rig (camera names), per camera, the median px distance between each used detection's confident
    joints and the reprojection of its person's triangulated joints, scaled to the rig's median focal length
    (``fx``; a 4K camera's pixels are a quarter of a 1080p one's angle: compared as they are, its detector
    noise looked 3x that of the others), so that cameras of different resolutions compare (predictions
    without ``edges``, e.g. read back from a file, are not counted; at most ``MISFIT_MAX_FRAMES`` frames,
    evenly spaced)."""
    out: dict[tuple[str, ...], list[list[float]]] = {}
    step = max(1, -(-len(preds) // MISFIT_MAX_FRAMES))
    for k in range(0, min(len(frames), len(preds)), step):
        f, p = frames[k], preds[k]
        P = p.poses.shape[0]
        if not P or p.edges is None or p.edges.shape[1] != f.num_views:
            continue
        cams = f.cameras
        uv, depth = cams.project(torch.as_tensor(p.poses, dtype=cams.dtype))  # (V, P, J, 2), (V, P, J)
        uv, depth = uv.cpu().numpy(), depth.cpu().numpy()
        valid = p.triangulated()
        fx = cams.K[:, 0, 0].cpu().double().numpy()
        scale = float(np.median(fx)) / fx  # (V,) px of camera v -> px at the rig's median focal length
        rig = out.setdefault(tuple(cams.names), [[] for _ in range(f.num_views)])
        for i, v in zip(*np.nonzero(p.edges >= 0)):
            d = np.asarray(f.views[v].poses)[p.edges[i, v]]  # (J, 3)
            ok = (d[:, 2] >= MISFIT_MIN_SCORE) & valid[i] & (depth[v, i] > 0)
            if ok.sum() >= MISFIT_MIN_JOINTS:
                rig[v].append(float(scale[v] * np.median(np.linalg.norm(uv[v, i] - d[:, :2], axis=-1)[ok])))
    return out


def misfit_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> list[tuple[str, float, float]]:
    """``(camera name, its median px, the other cameras' median px)`` of the cameras whose detections fit
    the people's reprojection much worse than the rest of their rig's (see :data:`MISFIT_RATIO`)."""
    bad = []
    for names, errors in camera_reprojection_errors(frames, preds).items():
        medians = [float(np.median(e)) if len(e) >= MISFIT_MIN_DETECTIONS else None for e in errors]
        for v, m in enumerate(medians):
            others = [x for k, x in enumerate(medians) if k != v and x is not None]
            if m is not None and others:
                rest = float(np.median(others))
                if m > MISFIT_MIN_PX and m > MISFIT_RATIO * rest:
                    bad.append((names[v], m, rest))
    return bad


def warn_misfit_cameras(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """Warn about the cameras of :func:`misfit_cameras`: people are found with them, but their detections lie
    far from the people's reprojection, so their calibration (often the distortion) does not fit."""
    bad = misfit_cameras(frames, preds)
    if bad:
        listed = ", ".join(f"{name} ({m:.1f} px against {rest:.1f} px for the other cameras, at the rig's median "
                           "focal length)" for name, m, rest in bad)
        warnings.warn(f"the detections of camera(s) {listed} lie far from the triangulated people's reprojection "
                      "(median over the run): check that camera's calibration, above all its distortion "
                      "coefficients (order k1 k2 p1 p2 k3; docs/formats.md) and image size",
                      stacklevel=user_stacklevel())


def warn_about_result(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> None:
    """The checks of a finished run: nobody found although cameras see people
    (:func:`warn_if_nobody_found`), far fewer people found than the detections suggest
    (:func:`warn_if_few_people_found`), cameras whose detections went unused (:func:`warn_unused_cameras`),
    camera pairs that see the same place but rarely the same people
    (:func:`~dispose.pipeline.camera_agreement.warn_disagreeing_cameras`), cameras whose detections fit the
    people's reprojection much worse than the others' (:func:`warn_misfit_cameras`), people who look like
    mirror images (left and right swapped; :func:`~dispose.pipeline.handedness.warn_if_mirrored`)."""
    frames = _sequence_of(frames, Frame, "frames", "warn_about_result([frame], [pred])")
    preds = _sequence_of(preds, FramePrediction, "preds", "warn_about_result([frame], [pred])")
    warn_if_nobody_found(frames, preds)
    warn_if_few_people_found(frames, preds)
    warn_unused_cameras(frames, preds)
    warn_disagreeing_cameras(frames, preds)
    warn_misfit_cameras(frames, preds)
    warn_if_mirrored(preds)


def run_method(method: Method, frames: Sequence[Frame], progress: bool = True, desc: str = "frames",
               batch_frames: int = DEFAULT_BATCH_FRAMES, on_chunk: ChunkSink | None = None,
               check_result: bool = True) -> tuple[list[FramePrediction], RunTiming]:
    """Predict every frame, showing a progress bar; methods with ``predict_batch`` get chunks of
    ``batch_frames`` frames (1 = frame by frame). Frames built in Python get the readers' range
    warnings first; then (``check_result``) :func:`warn_about_result`. ``on_chunk`` receives each
    chunk's predictions, in frame order, as soon as they are done (to save them as a run goes)."""
    if isinstance(frames, Frame):
        raise DisposeInputError("frames must be a sequence of Frame, got one Frame", field="frames",
                                fix="pass a list, e.g. run_method(method, [frame]), or call method(frame) for one")
    if isinstance(batch_frames, bool) or not isinstance(batch_frames, int) or batch_frames < 1:
        raise DisposeInputError(f"batch_frames must be an integer >= 1, got {batch_frames!r}", field="batch_frames",
                                fix="1 = frame by frame; the default is 32")
    frames = list(frames)  # any iterable of frames (a generator too)
    check_in_memory_inputs(frames)
    out: list[FramePrediction] = []
    t0 = time.perf_counter()
    step = batch_frames if hasattr(method, "predict_batch") and batch_frames > 1 else 1
    with tqdm(total=len(frames), desc=desc, disable=not progress, unit="frame") as bar:
        for s in range(0, len(frames), step):
            chunk = list(frames[s: s + step])
            preds = predict_frames(method, chunk, batch_frames)
            if on_chunk is not None:
                on_chunk(preds)
            out += preds
            bar.update(len(chunk))
    if check_result:
        warn_about_result(frames, out)
    return out, RunTiming(time.perf_counter() - t0, len(frames))


def run_spec(spec: MethodSpec, frames: Sequence[Frame], workers: int = 1, progress: bool = True,
             desc: str = "frames", batch_frames: int = DEFAULT_BATCH_FRAMES, on_chunk: ChunkSink | None = None,
             check_result: bool = True) -> tuple[list[FramePrediction], RunTiming]:
    """Build the method of ``spec`` and run it: in this process (``workers`` = 1) or in a pool of
    ``workers`` single-thread processes (:mod:`dispose.pipeline.parallel`; start-up is timed too).
    ``on_chunk``: as in :func:`run_method`; ``check_result``: warn when nobody was found or a camera
    went unused (:func:`warn_about_result`; False: the caller does, e.g. over more frames)."""
    if workers < 1 or batch_frames < 1:
        raise DisposeInputError(f"workers={workers}, batch_frames={batch_frames}", field="--workers / --batch-frames",
                                fix="use at least 1 of each")
    usable = max(1, min(len(frames), os.cpu_count() or 1))
    if workers > usable:
        warnings.warn(f"{workers} workers for {len(frames)} frames on {os.cpu_count()} CPUs: using {usable} "
                      "(each worker is one single-thread process)", stacklevel=2)
        workers = usable
    if workers == 1:
        return run_method(spec.build(), frames, progress, desc, batch_frames, on_chunk, check_result)
    check_in_memory_inputs(frames)
    t0 = time.perf_counter()
    with ParallelRunner(spec, workers, batch_frames) as runner:
        out = runner.predict(frames, progress, desc, on_chunk)
    if check_result:
        warn_about_result(frames, out)
    return out, RunTiming(time.perf_counter() - t0, len(frames))


@dataclass(frozen=True)
class Panoptic15Scores:
    """Pose AP/recall/MPJPE, root AP/MDE and (when the frames know true identities) association errors."""

    pose: PoseEvalResult
    root: RootEvalResult
    association: AssociationResult | None


def score_panoptic15(frames: Sequence[Frame], preds: Sequence[FramePrediction]) -> Panoptic15Scores:
    """Score predictions against Panoptic-15 ground truth (VoxelPose protocol)."""
    pose_ev, root_ev, assoc_ev = PoseEvaluator(), RootEvaluator(), AssociationEvaluator()
    have_ids = True
    for frame, pred in zip(frames, preds):
        gt = frame.gt
        if gt is None or gt.joint_set != "panoptic15":
            continue
        pose_ev.add_frame(pred.poses, pred.scores, gt.poses, gt.visible)
        root_valid = gt.visible[:, 2]
        root_ev.add_frame(pred.poses[:, 2], pred.scores, gt.poses[root_valid, 2])
        if pred.edges is not None and all(v.person_ids is not None for v in frame.views):
            assoc_ev.add_frame(pred.edges, [np.asarray(v.person_ids) for v in frame.views])
        else:
            have_ids = False
    return Panoptic15Scores(pose_ev.result(), root_ev.result(), assoc_ev.result() if have_ids else None)


def score_pcp(frames: Sequence[Frame], preds: Sequence[FramePrediction], dataset: str) -> PcpBothResult:
    """Shelf/Campus PCP under both head conventions.

    The standard (``voxelpose``) convention uses the predicted face keypoints (mid-ear) where the
    predictions have them, as for COCO-17 predictions; otherwise the Panoptic-15 nose formula.
    """
    ev = DualPcpEvaluator(dataset=dataset)
    for frame, pred in zip(frames, preds):
        if frame.gt is None:
            continue
        ev.add_frame(pred.poses, frame.gt.poses, frame.gt.ids, pred_face=pred.face, pred_face_valid=pred.face_valid)
    return ev.result()


def assign_tracks(preds: Sequence[FramePrediction], cfg: TrackingConfig = TrackingConfig()
                  ) -> list[FramePrediction]:
    """``preds`` (frames of one recording) with ``track`` set: each person's identity across the frames
    (:func:`dispose.solvers.tracking.track_people`)."""
    preds = _sequence_of(preds, FramePrediction, "preds", "assign_tracks([pred])")
    ids = track_people([p.frame for p in preds], [p.poses for p in preds], [p.valid for p in preds], cfg)
    return [replace(p, track=t) for p, t in zip(preds, ids)]


def _identity_distances(pred: FramePrediction, frame: Frame) -> np.ndarray:
    """(P, G) mean distance (mm) of the predictions to the frame's ground-truth people over the joints both
    skeletons have (Shelf/Campus: the 12 limb joints of the 14-joint skeleton)."""
    gt = frame.gt
    if gt.joint_set == "panoptic15":
        return pose_distance_matrix(pred.poses, gt.poses, gt.visible)
    limbs = len(PANOPTIC15_TO_14_LIMBS)
    return pose_distance_matrix(pred.poses[:, list(PANOPTIC15_TO_14_LIMBS)], gt.poses[:, :limbs],
                                gt.visible[:, :limbs])


def score_identities(frames: Sequence[Frame], preds: Sequence[FramePrediction],
                     cfg: TrackingConfig = TrackingConfig()) -> IdentityResult:
    """Identity switches of the tracks that :func:`assign_tracks` gives ``preds``, against the frames' true
    identities (:mod:`dispose.evaluation.identity_metrics`). Each sequence (``frame.meta["sequence"]``) is
    tracked apart over all its frames, as ``dispose predict`` would, and scored on those with ground truth;
    a gap of more than ``cfg.max_gap_frames`` frames (e.g. between the two ranges of Campus's test split)
    ends every track, so the frames after it are scored as a sequence of their own (their people count as
    other identities for the switches and tracks per person; ``people`` counts each person of a sequence once)."""
    segments: list[list[int]] = []
    by_sequence: dict[object, list[int]] = {}
    for k, frame in enumerate(frames):
        by_sequence.setdefault(frame.meta.get("sequence"), []).append(k)
    for members in by_sequence.values():
        members = sorted(members, key=lambda k: frames[k].index)
        segments.append([members[0]])
        for prev, k in zip(members, members[1:]):
            if frames[k].index - frames[prev].index > cfg.max_gap_frames:
                segments.append([])
            segments[-1].append(k)
    distances, tracks, gt_ids = [], [], []
    track_base = gt_base = 0
    for members in segments:
        tracked = assign_tracks([preds[k] for k in members], cfg)
        scored = [(k, pred) for k, pred in zip(members, tracked) if frames[k].gt is not None]
        for k, pred in scored:
            distances.append(_identity_distances(pred, frames[k]))
            tracks.append(pred.track + track_base)
            gt_ids.append(np.asarray(frames[k].gt.ids, np.int64) + gt_base)
        track_base += 1 + max((int(p.track.max()) for p in tracked if p.track.size), default=0)
        gt_base += 1 + max((int(frames[k].gt.ids.max()) for k, _ in scored if frames[k].gt.num_people), default=0)
    people = {(frames[k].meta.get("sequence"), int(i)) for k in range(len(frames)) if frames[k].gt is not None
              for i in frames[k].gt.ids}
    return replace(identity_metrics(distances, tracks, gt_ids), people=len(people))  # each person once
