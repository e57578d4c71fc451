"""Predictions exported as CSV and TRC (`dispose export`), checked against the predictions they came from."""
from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from dispose.cli.main import main
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.pipeline.export import Z_UP_TO_Y_UP, ExportOptions, csv_text, trc_text
from dispose.pipeline.output import FramePrediction, read_predictions


def _frame(frame, tracks, seed=0):
    rng = np.random.default_rng(seed + frame)
    P = len(tracks)
    valid = np.ones((P, 15), bool)
    valid[0, 4] = False  # a joint seen in one camera: completed
    valid[0, 7] = False  # and one seen nowhere
    completed = np.zeros((P, 15), bool)
    completed[0, 4] = True
    return FramePrediction(frame, rng.uniform(-2000, 2000, (P, 15, 3)), np.full(P, 0.9), valid,
                           completed=completed, track=np.array(tracks))


def _rows(text):
    return list(csv.DictReader(io.StringIO(text)))


def test_csv_rows_hold_the_triangulated_joints_and_leave_the_others_empty():
    preds = [_frame(0, [3, 5]), _frame(1, [5])]
    rows = _rows(csv_text(preds))
    assert len(rows) == 3 * 15
    first = [r for r in rows if r["frame"] == "0" and r["track"] == "3"]
    assert [r["joint"] for r in first] == list(PANOPTIC15.joints)
    np.testing.assert_allclose([float(first[0][k]) for k in ("x_mm", "y_mm", "z_mm")], preds[0].poses[0, 0],
                               atol=5e-4)
    assert first[4]["x_mm"] == "" and first[4]["source"] == ""  # completed joints only with the option
    assert first[7]["x_mm"] == "" and first[7]["source"] == ""
    rows = _rows(csv_text(preds, ExportOptions(completed=True, up="y")))
    first = [r for r in rows if r["frame"] == "0" and r["track"] == "3"]
    assert first[4]["source"] == "completed" and first[7]["x_mm"] == ""
    np.testing.assert_allclose([float(first[4][k]) for k in ("x_mm", "y_mm", "z_mm")],
                               Z_UP_TO_Y_UP @ preds[0].poses[0, 4], atol=5e-4)
    x, y, z = preds[0].poses[0, 4]
    np.testing.assert_allclose(Z_UP_TO_Y_UP @ preds[0].poses[0, 4], [y, z, x])  # as Pose2Sim: z-up height -> y


def test_trc_has_one_row_per_frame_of_the_track_and_empty_markers_where_absent():
    preds = [_frame(10, [1]), _frame(12, [2]), _frame(14, [1, 2]), _frame(16, [1])]
    text = trc_text(preds, track=1, fps=50.0, name="t.trc", opts=ExportOptions(up="z"))
    lines = text.splitlines()
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "t.trc"]
    assert lines[2].split("\t") == ["50", "50", "4", "15", "mm", "50", "10", "4"]  # frames 10, 12, 14, 16
    assert lines[3].split("\t")[:3] == ["Frame#", "Time", "neck"] and lines[3].count("\t") == 2 + 14 * 3
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"] and lines[4].split("\t")[-1] == "Z15"
    data = [line.split("\t") for line in lines[6:]]
    assert [d[0] for d in data] == ["10", "12", "14", "16"] and data[1][1] == "0.240000"
    assert all(len(d) == 2 + 45 for d in data)
    assert set(data[1][2:]) == {""}  # frame 12: track 1 absent
    np.testing.assert_allclose(np.array(data[2][2:5], float), preds[2].poses[0, 0], atol=5e-4)
    assert data[0][2 + 3 * 7] == ""  # the joint seen nowhere
    with pytest.raises(DisposeInputError, match="positive number"):
        trc_text(preds, 1, 0.0, "t.trc")
    with pytest.raises(DisposeInputError, match="no person has track 9"):
        trc_text(preds, 9, 30.0, "t.trc")


def test_export_command_on_predict_output(tmp_path, capsys):
    from test_training_recording import _recording
    calib, dets = _recording(tmp_path, frames=4)
    poses = tmp_path / "poses.json"
    assert main(["predict", "--calibration", str(calib), "--detections", str(dets), "--out", str(poses),
                 "--method", "mvpose"]) == 0
    preds = read_predictions(poses)
    assert main(["export", str(poses), "--format", "csv", "--out", str(tmp_path / "p.csv")]) == 0
    rows = _rows((tmp_path / "p.csv").read_text())
    assert len(rows) == 15 * sum(p.poses.shape[0] for p in preds)
    assert main(["export", str(poses), "--format", "trc", "--out", str(tmp_path / "trc")]) == 2
    assert "needs the frame rate" in capsys.readouterr().err
    assert main(["export", str(poses), "--format", "trc", "--fps", "30", "--out", str(tmp_path / "trc")]) == 0
    tracks = sorted({int(t) for p in preds for t in p.track})
    files = sorted((tmp_path / "trc").glob("*.trc"))
    assert [f.name for f in files] == [f"track_{t}.trc" for t in tracks]
    data = np.genfromtxt(files[0], delimiter="\t", skip_header=6)
    person = [(p.frame, p.poses[list(p.track).index(tracks[0])], p.valid[list(p.track).index(tracks[0])])
              for p in preds if tracks[0] in p.track]
    for row, (frame, pose, valid) in zip(data, person):
        assert row[0] == frame
        expected = np.where(valid[:, None], pose @ Z_UP_TO_Y_UP.T, np.nan)  # trc: y up by default
        np.testing.assert_allclose(row[2:].reshape(15, 3), expected, atol=1e-3)
    doc = json.loads(poses.read_text())
    for fr in doc["frames"]:
        for person in fr["people"]:
            person.pop("track")
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert main(["export", str(tmp_path / "old.json"), "--format", "trc", "--fps", "30",
                 "--out", str(tmp_path / "trc2")]) == 2
    assert "have no track" in capsys.readouterr().err
