"""Prediction files in other tools' formats: a long CSV table (pandas, spreadsheets) and TRC marker files
(OpenSim, Pose2Sim; one file per track).

Both take :class:`~dispose.pipeline.output.FramePrediction` lists as :func:`~dispose.pipeline.output.read_predictions`
returns them: world millimetres, Panoptic-15 joints; a joint that was not triangulated is written empty (CSV)
or ``NaN`` (TRC), never the estimate that metrics use, or, with ``completed``, as its single-view completion
where it has one.

The TRC layout is the one OpenSim's writer produces and its ``TRCFileAdapter`` and Pose2Sim's readers take
(checked against them by a helper, 2026-12-25): tab-separated, the marker-name line ending in three tabs and
the X/Y/Z line in one, a blank line, then one row per frame without a trailing tab; a missing marker is
``NaN`` (an empty last cell is dropped by OpenSim's tokenizer, and whitespace-splitting readers shift empty
cells onto the wrong markers).
"""
from __future__ import annotations

import csv
import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from dispose.data.frame_gaps import index_step
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError, user_stacklevel
from dispose.fileio import atomic_write_text
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.smoothing import MIN_RUN_FRAMES, SmoothingReport, check_cutoff, smooth_trajectory

CSV_COLUMNS = ("frame", "track", "person", "score", "joint", "x_mm", "y_mm", "z_mm", "source")
TRC_PATH_FILE_TYPE = 4  # TRC header: "PathFileType 4 (X/Y/Z)", the version OpenSim and Pose2Sim write
# dispose's z-up world (x, y, z) as OpenSim's y-up (x', y', z') = (y, z, x): a cyclic permutation (a rotation),
# the same remap Pose2Sim applies to its z-up triangulations before writing TRC
Z_UP_TO_Y_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
DECIMALS_MM = 2  # as the prediction file's joints (10 micrometres)
TRC_UNITS = {"mm": 1.0, "m": 1e-3}  # TRC length units: factor from mm (Pose2Sim reads metres only)
# marker names: dispose's Panoptic-15 names, or those of Pose2Sim's HALPE_26 skeleton (its kinematics looks them up;
# its BODY_25 skeleton calls the mid-hip CHip; HALPE_26's head, toe and heel markers have no Panoptic-15 joint)
POSE2SIM_NAMES = {"neck": "Neck", "nose": "Nose", "mid_hip": "Hip", "l_shoulder": "LShoulder", "l_elbow": "LElbow",
                  "l_wrist": "LWrist", "l_hip": "LHip", "l_knee": "LKnee", "l_ankle": "LAnkle",
                  "r_shoulder": "RShoulder", "r_elbow": "RElbow", "r_wrist": "RWrist", "r_hip": "RHip",
                  "r_knee": "RKnee", "r_ankle": "RAnkle"}
MARKER_NAMES = ("dispose", "pose2sim")


@dataclass(frozen=True)
class ExportOptions:
    """How joints are exported.

    Attributes:
        completed: also write joints seen in one camera only, at their single-view completion (the file's
            ``completed``); False = triangulated joints only, the others missing.
        up: ``"z"`` (dispose's world, as predicted) or ``"y"`` (OpenSim's convention: :data:`Z_UP_TO_Y_UP`).
        units: TRC only, ``"m"`` or ``"mm"`` (:data:`TRC_UNITS`); the CSV is in mm.
        marker_names: TRC only, ``"dispose"`` (Panoptic-15 names) or ``"pose2sim"`` (:data:`POSE2SIM_NAMES`).
        smooth_hz: TRC only, the cut-off (Hz) of the zero-phase low-pass each track's joints go through
            (:mod:`dispose.pipeline.smoothing`, Pose2Sim's default filter); 0 = as predicted.
    """

    completed: bool = False
    up: str = "z"
    units: str = "m"
    marker_names: str = "dispose"
    smooth_hz: float = 0.0

    def __post_init__(self) -> None:
        if self.up not in ("y", "z"):
            raise DisposeInputError(f"up must be 'y' or 'z', got {self.up!r}", field="--up", fix="pass --up y or z")
        if self.units not in TRC_UNITS:
            raise DisposeInputError(f"units must be 'm' or 'mm', got {self.units!r}", field="--units",
                                    fix="pass --units m or mm")
        if self.marker_names not in MARKER_NAMES:
            raise DisposeInputError(f"marker names must be one of {MARKER_NAMES}, got {self.marker_names!r}",
                                    field="--marker-names", fix="pass --marker-names dispose or pose2sim")
        if self.smooth_hz != 0.0:
            check_cutoff(self.smooth_hz, math.inf)


def _joints(p: FramePrediction, opts: ExportOptions) -> tuple[np.ndarray, np.ndarray]:
    """(P, 15, 3) mm in the export's axes with NaN where nothing is written, and (P, 15) source labels."""
    tri = p.triangulated()
    comp = p.completed if (opts.completed and p.completed is not None) else np.zeros_like(tri)
    keep = tri | comp
    xyz = np.where(keep[..., None], p.poses, np.nan)
    if opts.up == "y":
        xyz = xyz @ Z_UP_TO_Y_UP.T
    source = np.where(tri, "triangulated", np.where(comp, "completed", ""))
    return xyz, source


def csv_text(preds: Sequence[FramePrediction], opts: ExportOptions = ExportOptions()) -> str:
    """One row per frame, person and joint (:data:`CSV_COLUMNS`), in mm; ``track`` empty when the file has none,
    coordinates empty for a joint not written."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for p in preds:
        xyz, source = _joints(p, opts)
        for i in range(p.poses.shape[0]):
            track = "" if p.track is None else int(p.track[i])
            for j, name in enumerate(PANOPTIC15.joints):
                writer.writerow([p.frame, track, i, f"{float(p.scores[i]):.4f}", name,
                                 *("" if not np.isfinite(v) else f"{v:.{DECIMALS_MM}f}" for v in xyz[i, j]),
                                 source[i, j]])
    return out.getvalue()


def tracks_of(preds: Sequence[FramePrediction], path: str | Path) -> list[int]:
    """The track ids of the predictions, sorted; an error naming ``path`` when the people have none."""
    if any(p.poses.shape[0] and p.track is None for p in preds):
        raise DisposeInputError("the people have no track (identity across frames), which a TRC file needs", file=path,
                                field="frames[].people[].track",
                                fix="predict again with dispose predict (it numbers each person across frames)")
    return sorted({int(t) for p in preds if p.track is not None for t in p.track.tolist()})


def frame_step(preds: Sequence[FramePrediction]) -> int:
    """The step of the predictions' frame numbers: the greatest common divisor of their gaps (1 for one frame)."""
    return index_step(p.frame for p in preds)


def track_rows(preds: Sequence[FramePrediction], opts: ExportOptions = ExportOptions()
               ) -> dict[int, dict[int, np.ndarray]]:
    """``{track: {frame: (15, 3) joints}}`` of every tracked person, in the export's axes and TRC units, ``NaN``
    where not written; one pass over the frames (a person listed twice in one frame under one track: the first)."""
    out: dict[int, dict[int, np.ndarray]] = {}
    for p in preds:
        if p.track is None or not p.poses.shape[0]:
            continue
        xyz = _joints(p, opts)[0] * TRC_UNITS[opts.units]
        for i, track in enumerate(p.track.tolist()):
            out.setdefault(int(track), {}).setdefault(p.frame, xyz[i])
    return out


def trc_text(preds: Sequence[FramePrediction], track: int, fps: float, name: str,
             opts: ExportOptions = ExportOptions()) -> str:
    """The TRC file of one ``track``: a row per frame of the predictions' grid (:func:`frame_step`, over every
    frame of ``preds``) from the track's first frame to its last, ``Frame#`` = the frame number, ``Time`` =
    frame / ``fps`` s (``fps``: the rate of the frame numbers; ``DataRate`` = ``fps`` / step), the 15 joints as
    markers, ``NaN`` where not written; low-passed at ``opts.smooth_hz`` when it is set (a warning counts the
    runs too short to filter)."""
    text, report = _trc_document(track_rows(preds, opts).get(track, {}), track, frame_step(preds), fps, name, opts)
    _warn_short_runs(report)
    return text


def _warn_short_runs(report: SmoothingReport) -> None:
    if report.short_runs:
        warnings.warn(f"{report.short_runs} of {report.short_runs + report.filtered_runs} runs of a joint's known "
                      f"frames are shorter than {MIN_RUN_FRAMES} frames and were written unsmoothed (a gap, a short "
                      "track)", stacklevel=user_stacklevel())


def _check_fps(fps: float) -> None:
    if not (np.isfinite(fps) and fps > 0):
        raise DisposeInputError(f"the frame rate must be a positive number, got {fps!r}", field="--fps",
                                fix="give the cameras' frame rate, e.g. --fps 30")


def _trc_document(rows: dict[int, np.ndarray], track: int, step: int, fps: float, name: str,
                  opts: ExportOptions) -> tuple[str, SmoothingReport]:
    """:func:`trc_text` of one track's ``rows`` (:func:`track_rows`) on the grid of ``step``, and what the
    smoothing did (nothing when ``opts.smooth_hz`` is 0)."""
    _check_fps(fps)
    if not rows:
        raise DisposeInputError(f"no person has track {track}", field="track", fix="choose a track of the file")
    frames = range(min(rows), max(rows) + 1, step)
    rate = fps / step
    empty = np.full((len(PANOPTIC15.joints), 3), np.nan)
    xyz = np.stack([rows.get(f, empty) for f in frames])  # (T, 15, 3)
    report = SmoothingReport()
    if opts.smooth_hz:
        xyz, report = smooth_trajectory(xyz, rate, opts.smooth_hz)
    names = [POSE2SIM_NAMES[m] if opts.marker_names == "pose2sim" else m for m in PANOPTIC15.joints]
    decimals = DECIMALS_MM + (3 if opts.units == "m" else 0)
    lines = [f"PathFileType\t{TRC_PATH_FILE_TYPE}\t(X/Y/Z)\t{name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:.10g}\t{rate:.10g}\t{len(frames)}\t{len(names)}\t{opts.units}\t{fps:.10g}\t{frames.start}\t"
             f"{len(frames)}",
             "Frame#\tTime\t" + "".join(f"{m}\t\t\t" for m in names),
             "\t\t" + "".join(f"X{k}\tY{k}\tZ{k}\t" for k in range(1, len(names) + 1)),
             ""]
    for f, pose in zip(frames, xyz):
        lines.append(f"{f}\t{f / fps:.6f}\t" + "\t".join("NaN" if not np.isfinite(v) else f"{v:.{decimals}f}"
                                                         for v in pose.ravel()))
    return "\n".join(lines) + "\n", report


def write_csv(preds: Sequence[FramePrediction], path: str | Path, opts: ExportOptions = ExportOptions()) -> None:
    """:func:`csv_text` written atomically to ``path``."""
    atomic_write_text(path, csv_text(preds, opts))


# ours: the people's mean torso direction must lie within ~60 deg of +z for a y-up TRC to stand them up; it is
# only judged when the people agree on one (the mean of their unit torso directions is at least this long)
MIN_UP_Z_SHARE = 0.5
MIN_UP_AGREEMENT = 0.7
NECK, MID_HIP = PANOPTIC15.joints.index("neck"), PANOPTIC15.joints.index("mid_hip")


def people_up(preds: Sequence[FramePrediction]) -> np.ndarray | None:
    """(3,) the mean over person-frames of the unit mid-hip -> neck direction (both joints triangulated) in the
    predictions' world; its length says how well they agree (1: all alike). None when no one has both."""
    dirs = []
    for p in preds:
        tri = p.triangulated()
        both = tri[:, NECK] & tri[:, MID_HIP]
        d = p.poses[both, NECK] - p.poses[both, MID_HIP]
        n = np.linalg.norm(d, axis=1)
        ok = np.isfinite(n) & (n > 0)
        dirs.append(d[ok] / n[ok, None])
    dirs = np.concatenate(dirs) if dirs else np.zeros((0, 3))
    return dirs.mean(0) if len(dirs) else None


def warn_if_not_upright(preds: Sequence[FramePrediction], source: str | Path, opts: ExportOptions) -> None:
    """Warn when a y-up export would not stand the people up: their torsos agree on a direction in the file's
    world that is far from +z (a calibration whose world is not z up, e.g. aniposelib's first-camera frame)."""
    up = people_up(preds) if opts.up == "y" else None
    length = 0.0 if up is None else float(np.linalg.norm(up))
    if length >= MIN_UP_AGREEMENT and up[2] < MIN_UP_Z_SHARE * length:
        unit = up / length
        warnings.warn(f"{source}: the people's torsos point along ({', '.join(f'{x:+.2f}' for x in unit)}) in the "
                      "file's world, not up (+z): unless most of them lie down, its calibration's world is not z up, "
                      "so the y-up export lays them down; level the calibration (dispose calibration CALIB --level "
                      "--out calib.json) and predict again", stacklevel=3)


def write_trc_files(preds: Sequence[FramePrediction], folder: str | Path, fps: float, source: str | Path,
                    opts: ExportOptions = ExportOptions()) -> list[Path]:
    """One ``track_<k>.trc`` per track in ``folder`` (:func:`trc_text`), each written atomically; the paths.
    ``source`` names the predictions file in errors. A folder that holds ``track_*.trc`` files already (an
    earlier export) is refused: the folder would mix two exports."""
    folder = Path(folder)
    earlier = sorted(folder.glob("track_*.trc")) if folder.is_dir() else []
    if earlier:
        raise DisposeInputError(f"holds {len(earlier)} TRC file(s) of an earlier export (e.g. {earlier[0].name})",
                                file=folder, field="--out", fix="choose an empty folder, or delete those files")
    warn_if_not_upright(preds, source, opts)
    tracks = tracks_of(preds, source)
    rows, step = track_rows(preds, opts), frame_step(preds)  # every track's rows in one pass, one grid
    if opts.smooth_hz:
        _check_fps(fps)
        check_cutoff(opts.smooth_hz, fps / step)  # before any file is written
    written, report = [], SmoothingReport()
    for track in tracks:
        path = folder / f"track_{track}.trc"
        text, done = _trc_document(rows[track], track, step, fps, path.name, opts)
        atomic_write_text(path, text)
        written.append(path)
        report += done
    _warn_short_runs(report)
    return written
