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
from typing import Sequence

import numpy as np

from dispose.data.calibration import ImageSizeEstimatedWarning, calibration_stats, load_selected_cameras
from dispose.data.frames import Frame
from dispose.data.user_detections import (check_first_frame, detect_layout, detection_file_stats, load_user_frames,
                                          no_frames_in_range, range_coverage_note)
from dispose.geometry import Cameras
from dispose.errors import DisposeInputError
from dispose.fileio import file_stats, files_below

TO_THE_END = -1  # RecordingConfig.frames stop: every frame from start on
# how a recording's detections are read: RecordingConfig field -> the command-line flag of predict,
# pseudo-label and train (stored in a pseudo-label folder's run.data when given)
READING_FLAGS = {"cameras": "--cameras", "setup": "--setup", "min_score": "--min-score", "first_frame": "--first-frame"}
NO_LIMIT = 2**62  # a frame index and a frame count beyond any recording


@dataclass(frozen=True)
class RecordingConfig:
    """Which recording to train on; both paths empty = synthetic scenes.

    Attributes:
        calibration: calibration file (any format of ``load_calibration``, with image sizes).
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
        cameras: the calibration's cameras to use, in this order (``--cameras``; () = all).
        setup: a Panoptic camera setup such as CMU0 (``--setup``; "" = every camera of the file).
        min_score: 2D keypoints scoring below it are missing (``--min-score``, as ``dispose predict``).
        first_frame: BODY25 text files: the frame index of the files' first line (``--first-frame``).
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
    cameras: tuple[str, ...] = ()
    setup: str = ""
    min_score: float = 0.0
    first_frame: int = 0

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


def setting_text(flag: str, key: str, value) -> str:
    """A recording setting (a :class:`RecordingConfig` field ``key``) as the flag ``flag`` that gives it, e.g.
    ``--image-size 1032x776`` or ``--cameras 0,3``; an empty value as what leaving the flag out means (all
    cameras, the calibration's image sizes, the default). Messages about differing settings use it."""
    if key == "cameras":  # () = every camera of the calibration
        return f"{flag} {','.join(map(str, value))}" if value else "all cameras"
    if value in ("", None):
        default = {"image_size": "the calibration's image sizes", "setup": "every camera of the calibration"}
        return f"no {flag} ({default.get(key, 'default ' + repr(getattr(RecordingConfig(), key, None)))})"
    if key == "image_size" and isinstance(value, (list, tuple)) and len(value) == 2:
        return f"{flag} {value[0]}x{value[1]}"
    return f"{flag} {value}"


def recording_fingerprint(cfg: RecordingConfig) -> list[list]:
    """``[name, size, mtime_ns]`` of the calibration, of the detection files the reader uses
    (:func:`_detection_stats`) and of every file in the pseudo-label folder (recursively), so that
    caches notice changed files."""
    files = files_below(cfg.pseudo_labels) if cfg.pseudo_labels else []
    return (calibration_stats(cfg.calibration, str(Path(cfg.calibration)))
            + _detection_stats(cfg.calibration, cfg.detections, cfg.cameras, cfg.setup, full_paths=True)
            + file_stats(files, [str(f) for f in files]))


def recording_cameras(calibration: str | Path, image_size: tuple[int, ...] = (), setup: str = "",
                      cameras: Sequence[str] = (), quiet_estimate: bool = True
                      ) -> tuple[Cameras, list[int] | None, bool]:
    """The recording's cameras (the calibration, its Panoptic ``setup``, then the ``cameras`` subset),
    each one's index among the cameras read (those of the setup when one is given; None = all, in order;
    as ``dispose predict``) and whether the image sizes are known (given by the file or ``image_size``,
    not estimated). ``quiet_estimate``: no warning when the sizes are estimated (training refuses that
    case, and the warning would precede the refusal; ``dispose predict`` shows it). A calibration of one
    camera is an error."""
    options = {"image_size": tuple(image_size)} if image_size else {}
    if setup:
        options["setup"] = setup
    with warnings.catch_warnings():
        if quiet_estimate:
            warnings.simplefilter("ignore", ImageSizeEstimatedWarning)
        cams, view_ids, sizes_known = load_selected_cameras(calibration, cameras, at_least_two=True, **options)
    return cams, view_ids, sizes_known


def _detection_stats(calibration: str | Path, detections: str | Path, cameras: Sequence[str] = (),
                     setup: str = "", full_paths: bool = False) -> list[list]:
    """The stats of the files of the detection folder that the reader uses for the recording's cameras
    (:func:`~dispose.data.user_detections.detection_file_stats`; other files there, e.g. a README, do not
    count)."""
    with warnings.catch_warnings():  # the loaders warn once already when they read the recording
        warnings.simplefilter("ignore")
        cams, view_ids, _ = recording_cameras(calibration, setup=setup, cameras=cameras)
    return detection_file_stats(detections, cams, view_ids, full_paths)


def source_fingerprint(calibration: str | Path, detections: str | Path, cameras: Sequence[str] = (),
                       setup: str = "") -> list[list]:
    """``[name, size, mtime_ns]`` of a recording's calibration (name ``calibration``) and of the
    detection files the reader uses (:func:`_detection_stats`, by file name): what ``dispose
    pseudo-label`` stores to notice later that the files it labelled have changed (``dispose predict``
    compares the same files)."""
    return calibration_stats(calibration, "calibration") + _detection_stats(calibration, detections, cameras, setup)


def recording_files_digest(calibration: str | Path, detections: str | Path, cameras: Sequence[str] = (),
                           setup: str = "") -> str:
    """A short digest of the names and sizes of a recording's calibration and of the detection files the
    reader uses (not their paths or times: a moved or copied recording keeps it)."""
    stats = [[name, size] for name, size, _ in source_fingerprint(calibration, detections, cameras, setup)]
    return hashlib.sha256(json.dumps(stats).encode()).hexdigest()[:16]


def synthetic_count(recorded: int, share: float) -> int:
    """How many synthetic frames join ``recorded`` recording frames for a synthetic ``share``."""
    return int(round(recorded * share / (1.0 - share)))


def evenly_spaced(count: int, limit: int) -> np.ndarray:
    """Indices of at most ``limit`` of ``count`` items, evenly spaced, first and last included."""
    return np.unique(np.linspace(0, count - 1, min(limit, count)).round().astype(int))


def load_recording_frames(calibration: str | Path, detections: str | Path, index_range: range,
                          image_size: tuple[int, ...] = (), cameras: Sequence[str] = (), setup: str = "",
                          min_score: float = 0.0, first_frame: int = 0) -> list[Frame]:
    """Every frame of a recording whose index lies in ``index_range``, in the recording's cameras
    (:func:`recording_cameras`); ``image_size``: (W, H) of every camera when the calibration gives none
    (VoxelPose layout); ``min_score`` and ``first_frame`` as ``dispose predict``'s flags.

    Raises :class:`DisposeInputError` when neither gives image sizes (BODY25 coordinates, the models'
    inputs and the pseudo-labels' in-image tests need them), or ``first_frame`` is given for files that
    number their frames themselves.
    """
    cams, view_ids, sizes_known = recording_cameras(calibration, image_size, setup, cameras)
    if not sizes_known:
        raise DisposeInputError("the calibration gives no image sizes", file=calibration, field="--image-size",
                                fix="pass the cameras' size, e.g. --image-size 1032x776 for Shelf, or use a "
                                    "calibration with image sizes (native, Panoptic or 4D Association)")
    layout = detect_layout(Path(detections), cams, view_ids)
    check_first_frame(first_frame, layout, detections)
    return load_user_frames(detections, cams, layout, min_score=min_score, first_frame=first_frame,
                            view_ids=view_ids, index_range=index_range)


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
    def read(span: range) -> list[Frame]:
        return load_recording_frames(cfg.calibration, cfg.detections, span, cfg.image_size, cfg.cameras, cfg.setup,
                                     cfg.min_score, cfg.first_frame)

    frames = read(frame_range(cfg))
    start, stop = cfg.frames
    text = f"{start}:{'' if stop == TO_THE_END else stop}"
    if not frames:
        held = read(range(NO_LIMIT)) if cfg.frames != (0, TO_THE_END) else []
        if not held:
            raise DisposeInputError("the recording holds no frames with detections", file=cfg.detections,
                                    field="--detections", fix="point to a folder of detection files (docs/formats.md)")
        raise no_frames_in_range(text, held, cfg.detections, held[0].meta["detections"])
    note = range_coverage_note(frames, frame_range(cfg) if stop != TO_THE_END else None, text,
                               frames[0].meta["detections"], cfg.first_frame)
    if note:
        warnings.warn(note, stacklevel=2)
    return [frames[i] for i in evenly_spaced(len(frames), cfg.max_frames)]


__all__ = ["READING_FLAGS", "setting_text", "RecordingConfig", "load_recording", "load_recording_frames",
           "recording_cameras", "frame_range", "evenly_spaced", "recording_fingerprint", "recording_files_digest", "source_fingerprint",
           "synthetic_count", "TO_THE_END", "NO_LIMIT"]
