"""Tests of the zero-phase low-pass of joint trajectories (dispose.pipeline.smoothing) and `export --smooth`."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import butter, filtfilt

from dispose.cli.main import main
from dispose.errors import DisposeInputError
from dispose.pipeline.export import ExportOptions, trc_text, write_trc_files
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.smoothing import MIN_RUN_FRAMES, smooth_trajectory


def _walk(T=200, rate=100.0, seed=0):
    """(T, 2, 3) mm: a 1 Hz swing plus 20 Hz jitter, and the swing alone."""
    t = np.arange(T) / rate
    clean = 300.0 * np.sin(2 * np.pi * t)[:, None, None] * np.array([1.0, 0.5, 0.2]) + np.array([0.0, 0.0, 900.0])
    clean = np.repeat(clean, 2, axis=1)
    noise = 20.0 * np.sin(2 * np.pi * 20.0 * t + 0.3)[:, None, None] + np.random.default_rng(seed).normal(0, 2, clean.shape)
    return clean + noise, clean


def test_low_pass_removes_the_jitter_without_lag():
    noisy, clean = _walk()
    out, report = smooth_trajectory(noisy, 100.0, 6.0)
    inner = slice(20, -20)  # away from the ends
    assert np.abs(out[inner] - clean[inner]).max() < 6.0 < np.abs(noisy[inner] - clean[inner]).max()
    lag = np.argmax(np.correlate(out[:, 0, 0] - out[:, 0, 0].mean(), clean[:, 0, 0] - clean[:, 0, 0].mean(), "full"))
    assert lag == len(clean) - 1  # zero phase: the best alignment is no shift
    assert report.filtered_runs == 2 and report.short_runs == 0


def test_same_as_pose2sims_filter():
    """Pose2Sim's filter: butter(order / 2, cut-off / Nyquist) in (b, a) form through filtfilt."""
    noisy, _ = _walk(seed=1)
    b, a = butter(2, 6.0 / (100.0 / 2), "low")
    np.testing.assert_allclose(smooth_trajectory(noisy, 100.0, 6.0)[0], filtfilt(b, a, noisy, axis=0), atol=1e-6)


def test_gaps_are_neither_filled_nor_bridged():
    noisy, _ = _walk()
    gappy = noisy.copy()
    gappy[90:95, 0] = np.nan  # joint 0 missing for 5 frames
    gappy[150:195, 1] = np.nan  # joint 1: a run of 5 frames left at the end
    out, report = smooth_trajectory(gappy, 100.0, 6.0)
    assert np.isnan(out[90:95, 0]).all() and np.isfinite(out[:90, 0]).all() and np.isfinite(out[95:, 0]).all()
    np.testing.assert_allclose(out[:90, 0], smooth_trajectory(noisy[:90, :1], 100.0, 6.0)[0][:, 0])
    np.testing.assert_allclose(out[95:, 0], smooth_trajectory(noisy[95:, :1], 100.0, 6.0)[0][:, 0])
    np.testing.assert_array_equal(out[195:, 1], noisy[195:, 1])  # too short: as it was
    assert report.filtered_runs == 3 and report.short_runs == 1


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 60), st.floats(0.5, 14.0), st.integers(0, 10_000))
def test_never_makes_nan_or_inf_and_keeps_missing_joints_missing(T, cutoff, seed):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 1e4, (T, 3, 3))
    xyz[rng.random((T, 3)) < 0.2] = np.nan
    out, _ = smooth_trajectory(xyz, 30.0, cutoff)
    known = np.isfinite(xyz).all(-1)
    assert np.isfinite(out[known]).all() and np.isnan(out[~known]).all()


def test_bad_cut_offs_are_refused():
    noisy, _ = _walk(T=30)
    with pytest.raises(DisposeInputError, match="not below half the data rate"):
        smooth_trajectory(noisy, 30.0, 15.0)
    with pytest.raises(DisposeInputError, match="positive frequency"):
        smooth_trajectory(noisy, 30.0, -1.0)
    with pytest.raises(DisposeInputError, match="positive frequency"):
        ExportOptions(smooth_hz=float("nan"))


def _track(frames, seed=0):
    rng = np.random.default_rng(seed)
    return [FramePrediction(f, 1000.0 + rng.normal(0, 30, (1, 15, 3)), np.full(1, 0.9), np.ones((1, 15), bool),
                            track=np.array([4])) for f in frames]


def test_trc_export_smooths_on_the_file_grid(tmp_path):
    preds = _track(range(0, 80, 2))
    raw = trc_text(preds, 4, 60.0, "t.trc", ExportOptions(units="mm", up="z"))
    smooth = trc_text(preds, 4, 60.0, "t.trc", ExportOptions(units="mm", up="z", smooth_hz=4.0))
    values = [np.array([line.split("\t")[2:] for line in text.splitlines()[6:]], float) for text in (raw, smooth)]
    expected, _ = smooth_trajectory(values[0].reshape(-1, 15, 3), 30.0, 4.0)  # the rows are 30 per second
    np.testing.assert_allclose(values[1].reshape(-1, 15, 3), expected, atol=2e-2)  # both written to 0.01 mm
    assert values[1].std(0).mean() < 0.7 * values[0].std(0).mean()  # white jitter: 4 of 15 Hz pass
    with pytest.raises(DisposeInputError, match="not below half the data rate"):
        write_trc_files(preds, tmp_path, 60.0, "p.json", ExportOptions(smooth_hz=15.0))
    assert not list(tmp_path.iterdir())  # refused before any file was written
    short = _track(range(MIN_RUN_FRAMES - 1))
    with pytest.warns(UserWarning, match="shorter than 10 frames and were written unsmoothed"):
        write_trc_files(short, tmp_path, 30.0, "p.json", ExportOptions(smooth_hz=4.0))


def test_export_command_smooth_flag(tmp_path, capsys):
    from test_training_recording import _recording
    calib, dets = _recording(tmp_path, frames=4)
    poses = tmp_path / "poses.json"
    assert main(["predict", "--calibration", str(calib), "--detections", str(dets), "--out", str(poses),
                 "--method", "mvpose"]) == 0
    assert main(["export", str(poses), "--format", "csv", "--smooth", "6", "--out", str(tmp_path / "p.csv")]) == 2
    assert "--smooth applies to TRC files only" in capsys.readouterr().err
    assert main(["export", str(poses), "--format", "trc", "--fps", "30", "--smooth", "0",
                 "--out", str(tmp_path / "t0")]) == 2
    assert "positive frequency" in capsys.readouterr().err
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 4 frames: shorter than a filtered run
        assert main(["export", str(poses), "--format", "trc", "--fps", "30", "--smooth", "6",
                     "--out", str(tmp_path / "t")]) == 0
    assert "low-passed at 6 Hz" in capsys.readouterr().out
