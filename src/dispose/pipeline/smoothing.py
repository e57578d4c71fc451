"""Zero-phase low-pass filtering of a track's joint trajectories (``dispose export --smooth HZ``).

The filter is the one motion-capture users know from Pose2Sim's default: a Butterworth low-pass of
order 4, run forwards and backwards (a 2nd-order design through ``scipy.signal.sosfiltfilt``), so the
result has no phase lag. Each joint coordinate is filtered over each run of consecutive frames where
it is known; a missing joint (``NaN``) is never invented, and a gap splits the run (nothing is
filtered across it). Runs shorter than :data:`MIN_RUN_FRAMES` stay as they are.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfiltfilt

from dispose.errors import DisposeInputError

# Pose2Sim's default Butterworth filter: order 4, cut-off 6 Hz (its Config.toml); filtfilt doubles the order of
# the design, so the design is of order SMOOTH_ORDER // 2, as Pose2Sim's own filter does
SMOOTH_ORDER = 4
POSE2SIM_CUTOFF_HZ = 6.0
# ours: shorter runs of known frames are left raw; sosfiltfilt's default padding of a 2nd-order section
# (3 * (2 * sections + 1) = 9 samples) needs more samples than that
MIN_RUN_FRAMES = 10


@dataclass(frozen=True)
class SmoothingReport:
    """What :func:`smooth_trajectory` did: runs filtered, and runs left raw because they were too short."""

    filtered_runs: int = 0
    short_runs: int = 0

    def __add__(self, other: "SmoothingReport") -> "SmoothingReport":
        return SmoothingReport(self.filtered_runs + other.filtered_runs, self.short_runs + other.short_runs)


def check_cutoff(cutoff_hz: float, rate_hz: float) -> None:
    """Refuse a cut-off that is not positive or not below the Nyquist frequency ``rate_hz / 2`` (``rate_hz``
    inf: only the sign is checked), and a data rate that is not positive."""
    if not rate_hz > 0:
        raise DisposeInputError(f"the data rate must be a positive number, got {rate_hz!r} frames/s", field="--fps",
                                fix="give the cameras' frame rate, e.g. --fps 30")
    if not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise DisposeInputError(f"the smoothing cut-off must be a positive frequency, got {cutoff_hz!r} Hz",
                                field="--smooth", fix=f"e.g. --smooth {POSE2SIM_CUTOFF_HZ:g} (Pose2Sim's default)")
    if cutoff_hz >= rate_hz / 2:
        raise DisposeInputError(f"a {cutoff_hz:g} Hz cut-off is not below half the data rate ({rate_hz:g} frames/s)",
                                field="--smooth", fix=f"choose a cut-off below {rate_hz / 2:g} Hz (6 Hz is usual "
                                                      "for walking), or check --fps")


def _runs(known: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in ``known`` (T,)."""
    edges = np.diff(np.concatenate([[0], known.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0].tolist(), np.nonzero(edges == -1)[0].tolist()))


def smooth_trajectory(xyz: np.ndarray, rate_hz: float, cutoff_hz: float) -> tuple[np.ndarray, SmoothingReport]:
    """Low-pass ``xyz`` (T, J, 3) sampled at ``rate_hz`` frames/s, ``NaN`` where a joint is missing.

    Returns the filtered copy (``NaN`` where the input is) and the runs filtered / left raw (counted per
    joint: a joint's three coordinates are known together).
    """
    check_cutoff(cutoff_hz, rate_hz)
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise DisposeInputError(f"a trajectory must be (T, J, 3), got shape {xyz.shape}", field="xyz",
                                fix="pass one (J, 3) pose per frame, NaN where a joint is missing")
    sos = butter(SMOOTH_ORDER // 2, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    out = xyz.copy()
    filtered = short = 0
    known = np.isfinite(xyz).all(-1)  # (T, J)
    for j in range(xyz.shape[1]):
        for start, stop in _runs(known[:, j]):
            if stop - start < MIN_RUN_FRAMES:
                short += 1
                continue
            out[start:stop, j] = sosfiltfilt(sos, xyz[start:stop, j], axis=0)
            filtered += 1
    out[~known] = np.nan
    return out, SmoothingReport(filtered, short)
