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
                               atol=5e-3)
    assert first[4]["x_mm"] == "" and first[4]["source"] == ""  # completed joints only with the option
    assert first[7]["x_mm"] == "" and first[7]["source"] == ""
    rows = _rows(csv_text(preds, ExportOptions(completed=True, up="y")))
    first = [r for r in rows if r["frame"] == "0" and r["track"] == "3"]
    assert first[4]["source"] == "completed" and first[7]["x_mm"] == ""
    np.testing.assert_allclose([float(first[4][k]) for k in ("x_mm", "y_mm", "z_mm")],
                               Z_UP_TO_Y_UP @ preds[0].poses[0, 4], atol=5e-3)
    x, y, z = preds[0].poses[0, 4]
    np.testing.assert_allclose(Z_UP_TO_Y_UP @ preds[0].poses[0, 4], [y, z, x])  # as Pose2Sim: z-up height -> y


def _opensim_fields(line: str) -> list[str]:
    """A line split as OpenSim's FileAdapter::tokenize does: tab-separated, an empty last field dropped."""
    fields = line.split("\t")
    return fields[:-1] if fields and fields[-1] == "" else fields


def test_trc_has_one_row_per_frame_of_the_grid_and_nan_markers_where_absent():
    # frames 10..16 at step 2 in the file; track 1 at 10, 14, 16 (absent at 12); track 2 at 12 and 14
    preds = [_frame(10, [1]), _frame(12, [2]), _frame(14, [1, 2]), _frame(16, [1])]
    text = trc_text(preds, track=1, fps=50.0, name="t.trc", opts=ExportOptions(up="z", units="mm"))
    lines = text.splitlines()
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", "t.trc"]
    # the rows are 2 frames apart: DataRate 25 of the frame numbers' 50 (OrigDataRate)
    assert lines[2].split("\t") == ["25", "25", "4", "15", "mm", "50", "10", "4"]
    assert lines[3].startswith("Frame#\tTime\tneck\t\t\tnose\t") and lines[3].endswith("r_ankle\t\t\t")
    assert lines[4].startswith("\t\tX1\tY1\tZ1\t") and lines[4].endswith("Z15\t") and lines[5] == ""
    data = [line.split("\t") for line in lines[6:]]
    assert [d[0] for d in data] == ["10", "12", "14", "16"] and data[1][1] == "0.240000"
    assert all(len(_opensim_fields("\t".join(d))) == 2 + 45 for d in data)  # OpenSim's row-length check
    assert set(data[1][2:]) == {"NaN"}  # frame 12: track 1 absent
    np.testing.assert_allclose(np.array(data[2][2:5], float), preds[2].poses[0, 0], atol=5e-3)
    assert data[0][2 + 3 * 7] == "NaN"  # the joint seen nowhere
    two = trc_text(preds, track=2, fps=50.0, name="u.trc").splitlines()
    assert two[2].split("\t")[:3] == ["25", "25", "2"] and two[2].split("\t")[4] == "m"  # frames 12, 14; metres
    np.testing.assert_allclose(np.array(two[7].split("\t")[2:5], float),
                               preds[2].poses[1, 0] / 1000,
                               atol=5e-6)
    # the grid is the file's, not the track's: frames 10..18 at step 2, a track at 10, 14 and 18 only (its own
    # gaps of 4 would give 3 rows at half the rate)
    grid = [_frame(10, [7]), _frame(12, [1]), _frame(14, [7]), _frame(16, [1]), _frame(18, [7])]
    rows = trc_text(grid, track=7, fps=30.0, name="g.trc").splitlines()
    assert rows[2].split("\t")[:3] == ["15", "15", "5"] and [r.split("\t")[0] for r in rows[6:]] == [
        "10", "12", "14", "16", "18"]
    assert set(rows[7].split("\t")[2:]) == {"NaN"} == set(rows[9].split("\t")[2:])
    ntsc = trc_text(preds, 1, 30000 / 1001, "n.trc").splitlines()[2].split("\t")
    assert ntsc[5] == "29.97002997"  # the frame rate to 10 digits, not 29.97
    names = trc_text(preds, 1, 50.0, "t.trc", ExportOptions(marker_names="pose2sim")).splitlines()[3]
    assert names.startswith("Frame#\tTime\tNeck\t\t\tNose\t\t\tHip\t") and "RAnkle" in names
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
    assert main(["export", str(poses), "--format", "csv", "--fps", "30", "--out", str(tmp_path / "q.csv")]) == 2
    assert "--fps applies to TRC files only" in capsys.readouterr().err
    assert main(["export", str(poses), "--format", "trc", "--fps", "30", "--units", "mm",
                 "--out", str(tmp_path / "trc")]) == 0
    tracks = sorted({int(t) for p in preds for t in p.track})
    files = sorted((tmp_path / "trc").glob("*.trc"))
    assert [f.name for f in files] == [f"track_{t}.trc" for t in tracks]
    checked = 0
    for track, path in zip(tracks, files):
        rows = {int(r[0]): r[2:].reshape(15, 3) for r in np.atleast_2d(np.genfromtxt(path, delimiter="\t",
                                                                                     skip_header=6))}
        for p in preds:
            if track in p.track:
                i = list(p.track).index(track)
                expected = np.where(p.valid[i][:, None], p.poses[i] @ Z_UP_TO_Y_UP.T, np.nan)  # trc: y up
                np.testing.assert_allclose(rows.pop(p.frame), expected, atol=1e-2)
                checked += 1
        assert all(np.isnan(r).all() for r in rows.values())  # the other rows: frames where the track is absent
    assert checked == sum(p.poses.shape[0] for p in preds)
    assert main(["export", str(poses), "--format", "trc", "--fps", "30", "--out", str(tmp_path / "trc")]) == 2
    assert "TRC file(s) of an earlier export" in capsys.readouterr().err  # the folder would mix two exports
    doc = json.loads(poses.read_text())
    for fr in doc["frames"]:
        for person in fr["people"]:
            person.pop("track")
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert main(["export", str(tmp_path / "old.json"), "--format", "trc", "--fps", "30",
                 "--out", str(tmp_path / "trc2")]) == 2
    assert "have no track" in capsys.readouterr().err


def test_a_y_up_export_of_people_lying_in_the_world_warns(tmp_path):
    """People whose torsos do not point along +z (a calibration whose world is y down): the y-up TRC would lay them
    down, and the export says so; upright people give no warning."""
    import warnings
    from dispose.pipeline.export import people_up, write_trc_files
    from dispose.regression.prior import MEAN_POSE_P15_MM
    upright = FramePrediction(0, np.asarray(MEAN_POSE_P15_MM, float)[None], np.ones(1), np.ones((1, 15), bool),
                              track=np.array([0]))
    assert people_up([upright])[2] > 0.99
    lying = [FramePrediction(0, np.stack([upright.poses[0] @ np.array(m, float).T for m in rotations]), np.ones(2),
                             np.ones((2, 15), bool), track=np.array([0, 1]))
             for rotations in ([[[0, 0, 1], [0, 1, 0], [-1, 0, 0]], [[0, 0, -1], [0, 1, 0], [1, 0, 0]]],)]
    assert np.linalg.norm(people_up(lying)) < 0.1  # two patients lying head to foot: no agreed direction
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_trc_files(lying, tmp_path / "c", 30.0, "p.json", ExportOptions(up="y"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_trc_files([upright], tmp_path / "a", 30.0, "p.json", ExportOptions(up="y"))
    y_down = FramePrediction(0, upright.poses @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T, np.ones(1),
                             np.ones((1, 15), bool), track=np.array([0]))  # the world's z up became -y
    with pytest.warns(UserWarning, match="torsos point along .* not up \\(\\+z\\).*--level"):
        write_trc_files([y_down], tmp_path / "b", 30.0, "p.json", ExportOptions(up="y"))
