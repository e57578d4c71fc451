"""Stored pseudo-labels of a recording as training labels (``dispose train ... --pseudo-labels DIR``).

``dispose pseudo-label --calibration FILE --detections DIR --out LABELS`` labels a recording once
(resumable, with either training-free solver); both trainers can then read ``LABELS`` instead of
running the solver again: Stage I takes each frame's correspondences, Stage II the whole
:class:`~dispose.solvers.pseudo_label_format.PseudoLabelFrame` (curated 2D, pseudo-3D). The
inputs stay the recording's own detections. Only labelled frames are trained on, and each must
hold as many detections per camera as the labels (else the labels belong to other detections).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Sequence

from dispose.data.frames import Frame
from dispose.data.recording import RecordingConfig, load_recording
from dispose.errors import DisposeInputError
from dispose.solvers.pseudo_label_format import (INDEX_FILE, PseudoLabelFrame, PseudoLabels, config_differences,
                                                 read_pseudo_labels, short_repr)
from dispose.solvers.pseudo_labels import PseudoLabelConfig, labelling_config

RELABEL_FIX = ("label this recording again: dispose pseudo-label --calibration FILE --detections DIR "
               "--out NEW_FOLDER, and pass --pseudo-labels NEW_FOLDER")


def read_recording_labels(rec: RecordingConfig) -> PseudoLabels:
    """The pseudo-label folder ``rec.pseudo_labels`` (format checks by the reader)."""
    path = Path(rec.pseudo_labels)
    if not (path / INDEX_FILE).is_file():
        raise DisposeInputError(f"no {INDEX_FILE}: not a pseudo-label folder", file=path, field="--pseudo-labels",
                                fix="pass a folder written by `dispose pseudo-label`")
    return read_pseudo_labels(path)


def load_labelled_recording(rec: RecordingConfig) -> list[Frame]:
    """:func:`~dispose.data.recording.load_recording`, keeping only the frames ``rec.pseudo_labels``
    holds when it is set (before spacing them by ``rec.max_frames``)."""
    if not rec.pseudo_labels:
        return load_recording(rec)
    return load_recording(rec, only=read_recording_labels(rec).frame_index.tolist())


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


def _check_frame(labels: PseudoLabels, label: PseudoLabelFrame, frame: Frame) -> None:
    for v, (stored, view) in enumerate(zip(label.poses2d, frame.views)):
        if stored.shape[0] != view.poses.shape[0]:
            raise DisposeInputError(f"frame {frame.index}, camera {frame.cameras.names[v]}: the pseudo-labels hold "
                                    f"{stored.shape[0]} detections, the recording {view.poses.shape[0]} (they were "
                                    "made from other detections)", file=labels.path, field="--pseudo-labels",
                                    fix=RELABEL_FIX)


def _warn_other_source(labels: PseudoLabels, rec: RecordingConfig) -> None:
    data = labels.config.get("run", {}).get("data")
    if isinstance(data, dict) and data.get("detections") and \
            Path(data["detections"]).resolve() != Path(rec.detections).resolve():
        warnings.warn(f"the pseudo-labels in {labels.path} were made from the detections {data['detections']}, "
                      f"training reads {rec.detections} (their detection counts agree)", stacklevel=3)


def stored_labels(rec: RecordingConfig, frames: Sequence[Frame]) -> list[PseudoLabelFrame]:
    """The stored label of each of ``frames`` (the recording's, in order), after checking that the
    folder labels this rig and these detections.

    Raises :class:`DisposeInputError` naming the folder, the frame and the camera when a frame is
    not labelled, the rig differs, or a camera's detection count differs.
    """
    labels = read_recording_labels(rec)
    if frames:
        _check_rig(labels, frames[0])
    _warn_other_source(labels, rec)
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


__all__ = ["load_labelled_recording", "stored_labels", "read_recording_labels", "labels_solver",
           "warn_other_settings"]
