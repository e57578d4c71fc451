"""Prediction files in other tools' formats: a long CSV table (pandas, spreadsheets) and TRC marker files
(OpenSim, Pose2Sim; one file per track).

Both take :class:`~dispose.pipeline.output.FramePrediction` lists as :func:`~dispose.pipeline.output.read_predictions`
returns them: world millimetres, Panoptic-15 joints; a joint that was not triangulated is written empty
(never the estimate that metrics use), or, with ``completed``, as its single-view completion where it has one.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text
from dispose.pipeline.output import FramePrediction

CSV_COLUMNS = ("frame", "track", "person", "score", "joint", "x_mm", "y_mm", "z_mm", "source")
TRC_PATH_FILE_TYPE = 4  # TRC header: "PathFileType 4 (X/Y/Z)", the version OpenSim and Pose2Sim write
# dispose's z-up world (x, y, z) as OpenSim's y-up (x', y', z') = (y, z, x): a cyclic permutation (a rotation),
# the same remap Pose2Sim applies to its z-up triangulations before writing TRC
Z_UP_TO_Y_UP = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
DECIMALS = 3  # mm, as the prediction file's joints (1 micrometre)


@dataclass(frozen=True)
class ExportOptions:
    """How joints are exported.

    Attributes:
        completed: also write joints seen in one camera only, at their single-view completion (the file's
            ``completed``); False = triangulated joints only, the others empty.
        up: ``"z"`` (dispose's world, as predicted) or ``"y"`` (OpenSim's convention:
            :data:`Z_UP_TO_Y_UP`).
    """

    completed: bool = False
    up: str = "z"

    def __post_init__(self) -> None:
        if self.up not in ("y", "z"):
            raise DisposeInputError(f"up must be 'y' or 'z', got {self.up!r}", field="--up", fix="pass --up y or z")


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


def _number(x: float) -> str:
    return "" if not np.isfinite(x) else f"{x:.{DECIMALS}f}"


def csv_text(preds: Sequence[FramePrediction], opts: ExportOptions = ExportOptions()) -> str:
    """One row per frame, person and joint (:data:`CSV_COLUMNS`); ``track`` empty when the file has none,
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
                                 *(_number(v) for v in xyz[i, j]), source[i, j]])
    return out.getvalue()


def tracks_of(preds: Sequence[FramePrediction], path: str | Path) -> list[int]:
    """The track ids of the predictions, sorted; an error naming ``path`` when the people have none."""
    if any(p.poses.shape[0] and p.track is None for p in preds):
        raise DisposeInputError("the people have no track (identity across frames), which a TRC file needs", file=path,
                                field="frames[].people[].track",
                                fix="predict again with dispose predict (it numbers each person across frames)")
    return sorted({int(t) for p in preds if p.track is not None for t in p.track.tolist()})


def trc_text(preds: Sequence[FramePrediction], track: int, fps: float, name: str,
             opts: ExportOptions = ExportOptions()) -> str:
    """The TRC file of one ``track``: a row per frame from its first to its last (frame numbers of the
    predictions, time = frame / ``fps`` s), the 15 joints as markers, empty where not written."""
    if not (np.isfinite(fps) and fps > 0):
        raise DisposeInputError(f"the frame rate must be a positive number, got {fps!r}", field="--fps",
                                fix="give the cameras' frame rate, e.g. --fps 30")
    rows = {}
    for p in preds:
        if p.track is None:
            continue
        hit = np.flatnonzero(p.track == track)
        if hit.size:
            rows[p.frame] = _joints(p, opts)[0][hit[0]]
    if not rows:
        raise DisposeInputError(f"no person has track {track}", field="track", fix="choose a track of the file")
    first, last = min(rows), max(rows)
    step = int(np.gcd.reduce(np.diff(sorted(rows)))) if len(rows) > 1 else 1
    frames = range(first, last + 1, step)
    markers = PANOPTIC15.joints
    lines = [f"PathFileType\t{TRC_PATH_FILE_TYPE}\t(X/Y/Z)\t{name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{fps:g}\t{fps:g}\t{len(frames)}\t{len(markers)}\tmm\t{fps:g}\t{first}\t{len(frames)}",
             "Frame#\tTime\t" + "\t".join(f"{m}\t\t" for m in markers).rstrip("\t"),
             "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, len(markers) + 1)),
             ""]
    empty = np.full((len(markers), 3), np.nan)
    for f in frames:
        xyz = rows.get(f, empty)
        lines.append(f"{f}\t{f / fps:.6f}\t" + "\t".join(_number(v) for v in xyz.ravel()))
    return "\n".join(lines) + "\n"


def write_csv(preds: Sequence[FramePrediction], path: str | Path, opts: ExportOptions = ExportOptions()) -> None:
    """:func:`csv_text` written atomically to ``path``."""
    atomic_write_text(path, csv_text(preds, opts))


def write_trc_files(preds: Sequence[FramePrediction], folder: str | Path, fps: float, source: str | Path,
                    opts: ExportOptions = ExportOptions()) -> list[Path]:
    """One ``track_<k>.trc`` per track in ``folder`` (:func:`trc_text`), each written atomically; the paths.
    ``source`` names the predictions file in errors."""
    folder = Path(folder)
    written = []
    for track in tracks_of(preds, source):
        path = folder / f"track_{track}.trc"
        atomic_write_text(path, trc_text(preds, track, fps, path.name, opts))
        written.append(path)
    return written
