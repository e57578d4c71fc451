"""Loss-curve PNGs from log.jsonl."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dispose.errors import DisposeInputError
from dispose.training.curves import CurvesConfig, ema, plot_loss_curves, read_train_log


def _write_log(path, n=30, negative_part=False):
    with open(path, "w") as f:
        for i in range(1, n + 1):
            rec = {"kind": "train", "step": 10 * i, "loss": 5.0 / i, "lr": 1e-4,
                   "parts": {"a": 3.0 / i, "b": (-1.0 if negative_part else 1.0) / i}}
            f.write(json.dumps(rec) + "\n")
            if i % 10 == 0:
                f.write(json.dumps({"kind": "eval", "step": 10 * i, "metrics": {"ap": 0.5}}) + "\n")
        f.write(json.dumps({"kind": "train", "step": 10 * (n + 1), "loss": None, "parts": {}, "lr": 1e-4}) + "\n")


def test_ema_matches_loop_reference():
    x = np.array([1.0, np.nan, 3.0, 2.0, 5.0])
    w, acc, norm, ref = 0.6, 0.0, 0.0, []
    for v in x:
        if not np.isnan(v):
            acc, norm = w * acc + (1 - w) * v, w * norm + (1 - w)
        ref.append(acc / norm)
    np.testing.assert_allclose(ema(x, w), ref)
    np.testing.assert_array_equal(ema(x, 0.0)[[0, 2, 3, 4]], x[[0, 2, 3, 4]])
    assert np.isnan(ema(np.array([np.nan, 1.0]), 0.5)[0])


@pytest.mark.parametrize("negative_part", [False, True])
def test_plot_writes_png(tmp_path, negative_part):
    _write_log(tmp_path / "log.jsonl", negative_part=negative_part)
    assert len(read_train_log(tmp_path / "log.jsonl")) == 31  # eval records left out
    out = plot_loss_curves(tmp_path / "log.jsonl", tmp_path / "plots" / "curves.png", CurvesConfig(dpi=40))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list((tmp_path / "plots").glob(".*"))  # no temp file left behind


def test_empty_and_bad_logs(tmp_path):
    (tmp_path / "empty.jsonl").write_text("")
    assert plot_loss_curves(tmp_path / "empty.jsonl", tmp_path / "e.png", CurvesConfig(dpi=30)).is_file()
    (tmp_path / "bad.jsonl").write_text('{"step": 1}\nnot json\n')
    with pytest.raises(DisposeInputError, match="line 2"):
        read_train_log(tmp_path / "bad.jsonl")
    with pytest.raises(DisposeInputError, match="cannot read"):
        read_train_log(tmp_path / "missing.jsonl")


def test_a_single_record_plots_without_warnings(tmp_path):
    import warnings
    # the first record of a `dispose train stage2 --steps 1` run (its learning rate at the start of the warm-up)
    rec = {"kind": "train", "step": 1, "loss": 8.231312924590645, "parts": {"affine": 1.47800107859102,
           "heatmap": 2.2149429080620197e-05}, "grad_norm": 28.9, "lr": 1.0000000000000001e-11, "skipped": 0}
    (tmp_path / "log.jsonl").write_text(json.dumps(rec) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "identical low and high ylims" of a flat axis included
        assert plot_loss_curves(tmp_path / "log.jsonl", tmp_path / "c.png", CurvesConfig(dpi=30)).is_file()


def test_statistics_among_the_logged_parts_stay_out_of_the_loss_panel():
    from dispose.training.curves import CurvesConfig, loss_parts
    parts = {"x_mse": np.ones(3), "positives": np.full(3, 12.0)}
    assert list(loss_parts(parts, CurvesConfig())) == ["x_mse"]
    assert list(loss_parts(parts, CurvesConfig(not_losses=()))) == ["x_mse", "positives"]
