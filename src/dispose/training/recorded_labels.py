"""Stored pseudo-labels of a recording as training labels (``dispose train ... --pseudo-labels DIR``).

``dispose pseudo-label --calibration FILE --detections DIR --out LABELS`` labels a recording once
(resumable, with either training-free solver); both trainers can then read ``LABELS`` instead of
running the solver again: Stage I takes each frame's correspondences, Stage II the whole
:class:`~dispose.solvers.pseudo_label_format.PseudoLabelFrame` (curated 2D, pseudo-3D). The
inputs stay the recording's own detections. Only labelled frames are trained on, and each must
hold as many detections per camera as the labels (else the labels belong to other detections).
"""
from __future__ import annotations

import functools
import hashlib
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Sequence

from dispose.data.frames import Frame
from dispose.data.recording import (NO_LIMIT, READING_FLAGS, TO_THE_END, RecordingConfig, evenly_spaced,
                                    load_recording, setting_text, source_fingerprint)
from dispose.errors import DisposeInputError
from dispose.solvers.pseudo_label_format import (INDEX_FILE, PseudoLabelFrame, PseudoLabels, config_differences,
                                                 read_pseudo_labels, short_repr)
from dispose.solvers.pseudo_labels import PseudoLabelConfig, labelling_config

RELABEL_FIX = ("label this recording again: dispose pseudo-label --calibration FILE --detections DIR "
               "--out NEW_FOLDER, and pass --pseudo-labels NEW_FOLDER")


def labels_folder(path: str | Path) -> Path:
    """``path`` (``--pseudo-labels``) checked to be a pseudo-label folder: a folder holding its index."""
    path = Path(path)
    if not path.exists():
        raise DisposeInputError("no such folder", file=path, field="--pseudo-labels",
                                fix="check the path: pass the --out folder of `dispose pseudo-label --calibration "
                                    "FILE --detections DIR`")
    if path.is_file():
        raise DisposeInputError("is a file: pass the pseudo-label folder", file=path, field="--pseudo-labels",
                                fix=f"pass {path.parent}")
    if not (path / INDEX_FILE).is_file():
        raise DisposeInputError(f"not a pseudo-label folder (no {INDEX_FILE})", file=path, field="--pseudo-labels",
                                fix="pass the --out folder of `dispose pseudo-label --calibration FILE "
                                    "--detections DIR`")
    return path


def read_recording_labels(rec: RecordingConfig) -> PseudoLabels:
    """The pseudo-label folder ``rec.pseudo_labels`` (format checks by the reader). A run reads it
    several times (frames, checks, messages): the last folders read are kept while their index is
    unchanged (every write rewrites the index)."""
    path = labels_folder(rec.pseudo_labels)
    st = (path / INDEX_FILE).stat()
    return _read_cached(str(path.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=2)
def _read_cached(path: str, index_size: int, index_mtime_ns: int) -> PseudoLabels:
    return read_pseudo_labels(path)


def load_labelled_recording(rec: RecordingConfig) -> list[Frame]:
    """:func:`~dispose.data.recording.load_recording`, keeping only the frames ``rec.pseudo_labels``
    holds when it is set (before spacing them by ``rec.max_frames``); warns when frames of the range
    are left out for want of a label."""
    if not rec.pseudo_labels:
        return load_recording(rec)
    labels = read_recording_labels(rec)
    _check_reading(labels, rec)  # before the frames: labels of another numbering would match none of them
    labelled = set(labels.frame_index.tolist())
    in_range = load_recording(replace(rec, max_frames=NO_LIMIT))
    frames = [f for f in in_range if f.index in labelled]
    if not frames:
        start, stop = rec.frames
        raise DisposeInputError(f"no frame with detections in frames {start}:{'end' if stop == TO_THE_END else stop}"
                                " has stored pseudo-labels", file=rec.pseudo_labels, field="--pseudo-labels",
                                fix="label these frames first: dispose pseudo-label --calibration FILE "
                                    "--detections DIR --frames START:STOP --out FOLDER")
    if len(frames) < len(in_range):
        warnings.warn(f"{len(in_range) - len(frames)} of the {len(in_range)} frames with detections in the range "
                      f"have no stored pseudo-labels in {rec.pseudo_labels} and are not trained on (label them "
                      "with `dispose pseudo-label ... --frames`)", stacklevel=2)
    return [frames[i] for i in evenly_spaced(len(frames), rec.max_frames)]


def warn_other_solver(rec: RecordingConfig, solver: str) -> None:
    """With synthetic frames mixed in (``synthetic_share``), say when ``solver`` (the run's, for those
    frames) is not the one that made the stored labels."""
    if not rec.pseudo_labels or rec.synthetic_share == 0:
        return
    made_by = labels_solver(read_recording_labels(rec))
    if made_by != solver:
        warnings.warn(f"the stored pseudo-labels were made by {made_by}, the run's synthetic frames are labelled "
                      f"by {solver} (the run's solver setting)", stacklevel=2)


def labels_solver(labels: PseudoLabels) -> str:
    """The solver that made the labels (``config.run.solver``), or ``"an unrecorded solver"``."""
    return str(labels.config.get("run", {}).get("solver", "an unrecorded solver"))


def _check_rig(labels: PseudoLabels, frame: Frame) -> None:
    index = labels.path / INDEX_FILE
    if labels.num_views != frame.num_views:
        raise DisposeInputError(f"the pseudo-labels have {labels.num_views} cameras, the calibration "
                                f"{frame.num_views}", file=index, field="num_views", fix=RELABEL_FIX)
    names = tuple(frame.cameras.names)
    if labels.camera_names and names and tuple(labels.camera_names) != names:
        raise DisposeInputError(f"the pseudo-labels' cameras are {list(labels.camera_names)}, the calibration's "
                                f"{list(names)}", file=index, field="camera_names", fix=RELABEL_FIX)


def _check_reading(labels: PseudoLabels, rec: RecordingConfig) -> None:
    """The labels must come from the recording read as training reads it (the same cameras, setup,
    minimum score and first frame; `dispose pseudo-label` stores those given, absent = the default):
    otherwise their frames or detections are other ones."""
    data = labels.config.get("run", {}).get("data")
    if not isinstance(data, dict):
        return  # labels of a dataset: _warn_other_source says so
    defaults = RecordingConfig()
    for key, flag in READING_FLAGS.items():
        ours, default = getattr(rec, key), getattr(defaults, key)
        ours, default = (list(ours), list(default)) if key == "cameras" else (ours, default)
        theirs = data.get(key, default)
        if theirs != ours:
            raise DisposeInputError(f"the pseudo-labels were made with {setting_text(flag, key, theirs)}, training "
                                    f"reads the recording with {setting_text(flag, key, ours)}",
                                    file=labels.path / INDEX_FILE,
                                    field=f"run.data.{key}",
                                    fix=f"train with the labels' {flag}, or label the recording again with this one")


def _check_frame(labels: PseudoLabels, label: PseudoLabelFrame, frame: Frame) -> None:
    for v, (stored, view) in enumerate(zip(label.poses2d, frame.views)):
        if stored.shape[0] != view.poses.shape[0]:
            raise DisposeInputError(f"frame {frame.index}, camera {frame.cameras.names[v]}: the pseudo-labels hold "
                                    f"{stored.shape[0]} detections, the recording {view.poses.shape[0]} (they were "
                                    "made from other detections)", file=labels.path, field="--pseudo-labels",
                                    fix=RELABEL_FIX)


def _warn_other_source(labels: PseudoLabels, rec: RecordingConfig) -> None:
    """After the count checks passed: warn when the labels name other files, or the files changed since."""
    run = labels.config.get("run", {})
    data = run.get("data")
    if isinstance(data, str):
        warnings.warn(f"the pseudo-labels in {labels.path} label the {run.get('dataset', 'dataset')} data {data} "
                      "(`dispose pseudo-label --data`), not a recording: their frame indices may number other "
                      "frames than the recording's (their detection counts agree)", stacklevel=3)
    if not isinstance(data, dict) or not data.get("detections"):
        return  # labels of a dataset (--data) or of an older dispose: only the counts could be checked
    if Path(data["detections"]).resolve() != Path(rec.detections).resolve():
        warnings.warn(f"the pseudo-labels in {labels.path} were made from the detections {data['detections']}, "
                      f"training reads {rec.detections} (their detection counts agree)", stacklevel=3)
    elif "files" in data and data["files"] != source_fingerprint(rec.calibration, rec.detections, rec.cameras,
                                                                 rec.setup):
        warnings.warn(f"the recording's files changed since {labels.path} was made (sizes or modification times "
                      "differ): its labels may not match the detections any more (label again with "
                      "`dispose pseudo-label ... --no-resume`)", stacklevel=3)


def labels_digest(path: str | Path) -> str:
    """A short digest of a pseudo-label folder's ``index.json``: it changes whenever frames are added
    or labelled again (every write rewrites the index)."""
    return hashlib.sha256((Path(path) / INDEX_FILE).read_bytes()).hexdigest()[:16]


def check_digest(rec: RecordingConfig) -> None:
    """A run that recorded its labels' digest must find the same labels (a resumed run trains on them)."""
    if not rec.pseudo_labels_digest:
        return
    path = Path(rec.pseudo_labels)
    if not (path / INDEX_FILE).is_file():
        raise DisposeInputError("the run was trained on the pseudo-labels in this folder, which are gone",
                                file=path, field="data.recording.pseudo_labels",
                                fix="restore the folder there, or start a new run (another --out)")
    if labels_digest(path) != rec.pseudo_labels_digest:
        raise DisposeInputError("the pseudo-labels changed since the run started (frames added or labelled "
                                "again), so a resumed run would train on other labels", file=path,
                                field="data.recording.pseudo_labels",
                                fix="start a new run (another --out) to train on the new labels")


def stored_labels(rec: RecordingConfig, frames: Sequence[Frame]) -> list[PseudoLabelFrame]:
    """The stored label of each of ``frames`` (the recording's, in order), after checking that the
    folder labels this rig and these detections.

    Raises :class:`DisposeInputError` naming the folder, the frame and the camera when a frame is
    not labelled, the rig differs, or a camera's detection count differs.
    """
    check_digest(rec)
    labels = read_recording_labels(rec)
    _check_reading(labels, rec)
    if frames:
        _check_rig(labels, frames[0])
    out = []
    for frame in frames:
        try:
            label = labels.frame(labels.position(frame.index))
        except KeyError:
            raise DisposeInputError(f"frame {frame.index} has no stored pseudo-labels", file=labels.path,
                                    field="--pseudo-labels", fix="label it (dispose pseudo-label ... --frames) "
                                    "or train on the labelled frames (--frames)") from None
        _check_frame(labels, label, frame)
        out.append(label)
    _warn_other_source(labels, rec)
    return out


def warn_other_settings(labels: PseudoLabels, cfg: PseudoLabelConfig) -> None:
    """Warn when the folder was labelled with other :class:`PseudoLabelConfig` settings than the run's
    (the run's apply to its synthetic frames only; the stored labels are used as they are)."""
    diffs = config_differences(labels.config.get("pseudo_labels", {}), labelling_config(cfg)["pseudo_labels"],
                               "pseudo_labels")
    if diffs:
        key, was, now = diffs[0]
        more = f" and {len(diffs) - 1} more" if len(diffs) > 1 else ""
        warnings.warn(f"the pseudo-labels in {labels.path} were made with {key} = {short_repr(was)}, the run's "
                      f"config has {short_repr(now)}{more}; the stored labels are used as they are", stacklevel=2)


__all__ = ["labels_folder", "load_labelled_recording", "stored_labels", "read_recording_labels", "labels_solver",
           "warn_other_settings", "warn_other_solver", "labels_digest", "check_digest"]
