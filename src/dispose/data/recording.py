"""A user's own recording as training data: calibration + 2D detections, no ground truth.

Both trainers (``dispose train stage1|stage2 --calibration FILE --detections DIR``) read it
through :func:`load_recording`; the formats are those of ``dispose predict`` (docs/formats.md).
Frame indices are the detection files' own (BODY25 text: 0 = the file's first frame).
``RecordingConfig.pseudo_labels`` names a ``dispose pseudo-label`` folder of the same recording
whose stored labels the trainers use instead of running the solver (read by
:mod:`dispose.training.recorded_labels`; this module only keeps the path).
"""
from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dispose.data.calibration import ImageSizeEstimatedWarning, check_reader_options, load_calibration_with_sizes
from dispose.data.frames import Frame
from dispose.data.user_detections import detection_files, load_user_frames
from dispose.errors import DisposeInputError
from dispose.fileio import file_stats, files_below

TO_THE_END = -1  # RecordingConfig.frames stop: every frame from start on
NO_LIMIT = 2**62  # a frame index and a frame count beyond any recording


@dataclass(frozen=True)
class RecordingConfig:
    """Which recording to train on; both paths empty = synthetic scenes.

    Attributes:
        calibration: calibration file (native, VoxelPose, Panoptic or 4D Association, with image sizes).
        detections: detection folder (COCO JSON per camera, BODY25 text per camera, VoxelPose pkl).
        frames: [start, stop) of the frame indices to use; stop -1 = to the end (ours).
        max_frames: at most this many of them, evenly spaced (ours; 384 = Stage I's cache size).
        synthetic_share: share of the training frames drawn from the stage's synthetic scenes
            besides the recording, in [0, 1) (ours; 0 = the recording only). A recording rarely
            holds every crowd size and viewpoint the model will meet.
        pseudo_labels: a ``dispose pseudo-label`` folder of this recording (ours; "" = the trainer
            labels the frames itself); only its labelled frames are used.
        pseudo_labels_digest: the digest of that folder's index when the run started ("" = not
            recorded), so that a resumed run refuses labels that changed since.
        image_size: (W, H) px of every camera, for a calibration that gives none (VoxelPose layout;
            ours, ``--image-size``); () = the calibration's own.
        files_digest: :func:`recording_files_digest` of the calibration and detections when the run
            started ("" = not recorded), so that a resumed run may find them moved, not changed.
    """

    calibration: str = ""
    detections: str = ""
    frames: tuple[int, int] = (0, TO_THE_END)
    max_frames: int = 384
    synthetic_share: float = 0.0
    pseudo_labels: str = ""
    pseudo_labels_digest: str = ""
    image_size: tuple[int, ...] = ()
    files_digest: str = ""

    def __post_init__(self) -> None:
        if self.image_size and (len(self.image_size) != 2 or min(self.image_size) < 1):
            raise DisposeInputError(f"image_size must be (W, H) in pixels, got {list(self.image_size)}",
                                    field="data.recording.image_size", fix="e.g. [1032, 776], or [] for the file's")
        if bool(self.calibration) != bool(self.detections):
            raise DisposeInputError("training on a recording needs both a calibration and detections",
                                    field="data.recording.calibration" if not self.calibration
                                    else "data.recording.detections",
                                    fix="give both (--calibration FILE --detections DIR), or neither")
        start, stop = self.frames
        if start < 0 or (stop != TO_THE_END and stop <= start):
            raise DisposeInputError(f"bad recording frame range {list(self.frames)}", field="data.recording.frames",
                                    fix="give [start, stop) with 0 <= start < stop, or stop -1 for all frames")
        if not 0.0 <= self.synthetic_share < 1.0:
            raise DisposeInputError(f"synthetic_share must lie in [0, 1), got {self.synthetic_share:g}",
                                    field="data.recording.synthetic_share", fix="e.g. 0.5 (half synthetic frames)")
        if self.pseudo_labels and not self.calibration:
            raise DisposeInputError("stored pseudo-labels need the recording they label",
                                    field="data.recording.pseudo_labels",
                                    fix="give --calibration FILE --detections DIR with --pseudo-labels")
        if self.max_frames < 1:
            raise DisposeInputError(f"max_frames must be >= 1, got {self.max_frames}",
                                    field="data.recording.max_frames", fix="e.g. 384")

    @property
    def enabled(self) -> bool:
        """True when the training frames come from this recording instead of synthetic scenes."""
        return bool(self.calibration)


def recording_fingerprint(cfg: RecordingConfig) -> list[list]:
    """``[name, size, mtime_ns]`` of the calibration, of the detection files the reader uses
    (:func:`_detection_files`) and of every file in the pseudo-label folder (recursively), so that
    caches notice changed files."""
    files = [Path(cfg.calibration)] + _detection_files(cfg.calibration, cfg.detections)
    if cfg.pseudo_labels:
        files += files_below(cfg.pseudo_labels)
    return file_stats(files, [str(f) for f in files])


def _detection_files(calibration: str | Path, detections: str | Path) -> list[Path]:
    """The files of the detection folder that the reader uses for the calibration's cameras
    (:func:`~dispose.data.user_detections.detection_files`; other files there, e.g. a README, do not count)."""
    with warnings.catch_warnings():  # the loaders warn once already when they read the recording
        warnings.simplefilter("ignore")
        cams, _ = load_calibration_with_sizes(calibration)
    return detection_files(detections, cams)


def source_fingerprint(calibration: str | Path, detections: str | Path) -> list[list]:
    """``[name, size, mtime_ns]`` of a recording's calibration (name ``calibration``) and of the
    detection files the reader uses (:func:`_detection_files`, by file name): what ``dispose
    pseudo-label`` stores to notice later that the files it labelled have changed (``dispose predict``
    compares the same files)."""
    det = _detection_files(calibration, detections)
    return file_stats([Path(calibration)] + det, ["calibration"] + [f.name for f in det])


def recording_files_digest(calibration: str | Path, detections: str | Path) -> str:
    """A short digest of the names and sizes of a recording's calibration and of the detection files the
    reader uses (not their paths or times: a moved or copied recording keeps it)."""
    stats = [[name, size] for name, size, _ in source_fingerprint(calibration, detections)]
    return hashlib.sha256(json.dumps(stats).encode()).hexdigest()[:16]


def synthetic_count(recorded: int, share: float) -> int:
    """How many synthetic frames join ``recorded`` recording frames for a synthetic ``share``."""
    return int(round(recorded * share / (1.0 - share)))


def evenly_spaced(count: int, limit: int) -> np.ndarray:
    """Indices of at most ``limit`` of ``count`` items, evenly spaced, first and last included."""
    return np.unique(np.linspace(0, count - 1, min(limit, count)).round().astype(int))


def load_recording_frames(calibration: str | Path, detections: str | Path, index_range: range,
                          image_size: tuple[int, ...] = ()) -> list[Frame]:
    """Every frame of a recording whose index lies in ``index_range``, in the calibration's cameras;
    ``image_size``: (W, H) of every camera when the calibration gives none (VoxelPose layout).

    Raises :class:`DisposeInputError` when neither gives image sizes (BODY25 coordinates, the models'
    inputs and the pseudo-labels' in-image tests need them).
    """
    size = {"image_size": tuple(image_size)} if image_size else {}
    check_reader_options(calibration, size)
    with warnings.catch_warnings():  # the estimate's warning (and its --image-size hint) would precede a refusal
        warnings.simplefilter("ignore", ImageSizeEstimatedWarning)
        cams, sizes_known = load_calibration_with_sizes(calibration, **size)
    if not sizes_known:
        raise DisposeInputError("the calibration gives no image sizes", file=calibration, field="--image-size",
                                fix="pass the cameras' size, e.g. --image-size 1032x776 for Shelf, or use a "
                                    "calibration with image sizes (native, Panoptic or 4D Association)")
    return load_user_frames(detections, cams, index_range=index_range)


def frame_range(cfg: RecordingConfig) -> range:
    """``cfg.frames`` as a range (stop -1: to the end)."""
    start, stop = cfg.frames
    return range(start, stop if stop != TO_THE_END else NO_LIMIT)


def load_recording(cfg: RecordingConfig) -> list[Frame]:
    """The recording's frames in ``cfg.frames``, at most ``cfg.max_frames`` evenly spaced, in the rig's cameras.

    Raises :class:`DisposeInputError` when the calibration gives no image sizes or when no frame
    with detections lies in the range.
    """
    if not cfg.enabled:
        raise DisposeInputError("no recording given", field="data.recording", fix="set calibration and detections")
    frames = load_recording_frames(cfg.calibration, cfg.detections, frame_range(cfg), cfg.image_size)
    if not frames:
        start, stop = cfg.frames
        where = f" in frames {start}:{'end' if stop == TO_THE_END else stop}"
        raise DisposeInputError(f"the recording holds no frames with detections{where}", file=cfg.detections,
                                field="--detections", fix="point to a folder of detections / check --frames")
    return [frames[i] for i in evenly_spaced(len(frames), cfg.max_frames)]


__all__ = ["RecordingConfig", "load_recording", "load_recording_frames", "frame_range", "evenly_spaced",
           "recording_fingerprint", "recording_files_digest", "source_fingerprint", "synthetic_count", "TO_THE_END", "NO_LIMIT"]
