"""`dispose predict` / `pseudo-label` on a user's rig: the checks that a camera does not fit the others,
a threshold that removes everything, a one-camera rig, a labelling that finds nobody."""
from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest

from dispose.cli.main import main
from dispose.data.calibration import load_calibration_with_sizes
from dispose.data.user_detections import load_user_frames
from coco_helpers import run_spec_interrupted_after
from test_training_recording import _recording


def _predict(calib, dets, out, *extra):
    return main(["predict", "--calibration", str(calib), "--detections", str(dets), "--out", str(out),
                 "--method", "compose", *extra])


def _camera_files(dets):
    return sorted(dets.glob("*.json"))


def test_a_camera_numbering_other_frames_or_holding_none_warns(tmp_path):
    calib, dets = _recording(tmp_path, frames=6)
    cams, _ = load_calibration_with_sizes(calib)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # all cameras number the same frames
        load_user_frames(dets, cams)
    first = _camera_files(dets)[0]
    entries = json.loads(first.read_text())
    for e in entries:
        e["image_id"] += 100  # this camera's file counts from 100
    first.write_text(json.dumps(entries))
    with pytest.warns(UserWarning, match=rf"camera '{first.stem}' has detections in frames 100..105, but only 0 of "
                                         r"those 6 frames have detections in another camera \(frames 0..5\)"):
        load_user_frames(dets, cams)
    first.write_text("[]")
    with pytest.warns(UserWarning, match=rf"camera '{first.stem}' has no detection in any frame") as caught:
        load_user_frames(dets, cams)
    assert not any("--min-score" in str(w.message) for w in caught)
    with pytest.warns(UserWarning, match=r"written for another camera \(or did --frames / --min-score remove them\?\)"):
        load_user_frames(dets, cams, index_range=range(0, 3))  # a chosen range: it may be the cause


def test_sporadic_detections_of_every_camera_are_no_frame_numbering_problem(tmp_path):
    """An empty scene's false detections: each camera has detections in 6 of 40 frames (30 draws); no camera is
    said to number other frames. A camera whose dense detections are shifted by 60 of 100 frames is."""
    calib, dets = _recording(tmp_path, frames=40)
    cams, _ = load_calibration_with_sizes(calib)
    full = {f: json.loads(f.read_text()) for f in _camera_files(dets)}
    for seed in range(30):
        rng = np.random.default_rng(seed)
        for f, entries in full.items():
            keep = set(rng.choice(40, 6, replace=False).tolist())
            f.write_text(json.dumps([e for e in entries if e["image_id"] in keep]))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            load_user_frames(dets, cams)
        assert not [w for w in caught if "must number the same frames" in str(w.message)], seed
    calib, dets = _recording(tmp_path / "shifted", frames=100)
    first = _camera_files(dets)[0]
    entries = json.loads(first.read_text())
    for e in entries:
        e["image_id"] += 60
    first.write_text(json.dumps(entries))
    with pytest.warns(UserWarning, match=rf"camera '{first.stem}' has detections in frames 60..159, but only 40 of"):
        load_user_frames(dets, cams)


def test_a_camera_named_file_of_no_calibration_camera_warns(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    cams, _ = load_calibration_with_sizes(calib)
    (dets / "cam_99.json").write_text("[]")
    (dets / "meta.json").write_text('{"recorded": "monday"}')  # not a detection file: not listed
    with pytest.warns(UserWarning, match=r"detection file\(s\) \['cam_99.json'\] have no camera in the calibration"):
        load_user_frames(dets, cams)


def test_min_score_that_removes_every_detection_is_named(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=2)
    assert _predict(calib, dets, tmp_path / "p.json", "--min-score", "1.0") == 0
    err = capsys.readouterr().err
    assert "reaches --min-score 1 (lower it); the output will be empty" in err and "holds no detections" not in err


def test_first_frame_of_coco_files_is_refused(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=1)
    assert _predict(calib, dets, tmp_path / "p.json", "--first-frame", "100") == 2
    assert "field '--first-frame'" in capsys.readouterr().err


def test_one_camera_is_refused(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=1)
    name = _camera_files(dets)[0].stem
    assert _predict(calib, dets, tmp_path / "p.json", "--cameras", name) == 2
    assert "--cameras" in capsys.readouterr().err
    doc = json.loads(calib.read_text())
    doc["cameras"] = doc["cameras"][:1]
    calib.write_text(json.dumps(doc))
    assert _predict(calib, dets, tmp_path / "p.json") == 2
    assert "the calibration has one camera" in capsys.readouterr().err
    for cameras in (name, f"{name},other"):  # said first: no choice among the one camera helps
        assert _predict(calib, dets, tmp_path / "p.json", "--cameras", cameras) == 2
        assert "the calibration has one camera" in capsys.readouterr().err


def test_pseudo_label_warns_when_nobody_is_found_and_says_when_nothing_is_left(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=2)
    doc = json.loads(calib.read_text())
    for c in doc["cameras"]:
        c["t"] = [x + 5000.0 for x in c["t"]]  # a calibration that does not fit the detections
    calib.write_text(json.dumps(doc))
    args = ["pseudo-label", "--calibration", str(calib), "--detections", str(dets), "--out", str(tmp_path / "pl")]
    assert main(args) == 0
    out = capsys.readouterr()
    assert "dispose pseudo-label: warning: no person found, although 2 frames" in out.err
    assert main(args) == 0
    assert "nothing to label: the 2 frames are in" in capsys.readouterr().out


def test_pseudo_label_names_a_camera_whose_detections_never_join_a_person(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=6)
    files = _camera_files(dets)
    a, b = files[0].read_text(), files[1].read_text()
    files[0].write_text(b)  # two cameras' files swapped
    files[1].write_text(a)
    assert main(["pseudo-label", "--calibration", str(calib), "--detections", str(dets),
                 "--out", str(tmp_path / "pl")]) == 0
    err = capsys.readouterr().err
    assert re.search(rf"camera\(s\) {files[0].stem} \(0 of its \d+ detections\), {files[1].stem} \(0 of its", err)
    assert "people are labelled (mostly) without them" in err and "are their files swapped?" in err


def test_a_resumed_predict_checks_the_cameras_over_its_saved_frames_too(tmp_path, monkeypatch, capsys):
    import dispose.cli.predict as predict_cli
    from dispose.pipeline import resumable
    calib, dets = _recording(tmp_path, frames=6)
    files = _camera_files(dets)
    a, b = files[0].read_text(), files[1].read_text()
    files[0].write_text(b)  # two cameras' files swapped
    files[1].write_text(a)
    assert _predict(calib, dets, tmp_path / "whole.json") == 0
    whole = re.search(rf"{files[0].stem} \(0 of its (\d+) detections\)", capsys.readouterr().err)
    assert whole
    monkeypatch.setattr(resumable, "PART_SECONDS", 0.0)
    real_run_spec = predict_cli.run_spec
    monkeypatch.setattr(predict_cli, "run_spec", run_spec_interrupted_after(real_run_spec, 4))
    assert _predict(calib, dets, tmp_path / "poses.json", "--batch-frames", "1") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    capsys.readouterr()
    assert _predict(calib, dets, tmp_path / "poses.json") == 0
    captured = capsys.readouterr()
    assert "resuming: 4 of 6 frames" in captured.out
    resumed = re.search(rf"{files[0].stem} \(0 of its (\d+) detections\)", captured.err)
    assert resumed and resumed.group(1) == whole.group(1)  # counted over all 6 frames, not the 2 predicted
    assert (tmp_path / "poses.json").read_text() == (tmp_path / "whole.json").read_text()


def test_keep_implausible_keeps_the_people_that_the_anatomy_check_removes(tmp_path, capsys):
    """Detections cut to 3 joints (shoulders and a hip) in every camera: the frame whose person is cut in every camera
    triangulates 3 joints of it (below the prediction filter's 4): removed by default, kept with --keep-implausible."""
    calib, dets = _recording(tmp_path, frames=3)
    for f in _camera_files(dets):
        entries = json.loads(f.read_text())
        first = {}
        for e in entries:
            first.setdefault(e["image_id"], e)  # one person per frame
        for e in first.values():
            kp = e["keypoints"]
            for j in range(17):
                if j not in (5, 6, 11):  # shoulders and the left hip (+ the neck)
                    kp[3 * j: 3 * j + 3] = [0.0, 0.0, 0.0]
        f.write_text(json.dumps(entries))
    out, kept = tmp_path / "a.json", tmp_path / "b.json"
    assert _predict(calib, dets, out, "--method", "mvpose") == 0
    assert _predict(calib, dets, kept, "--method", "mvpose", "--keep-implausible") == 0
    count = [sum(len(f["people"]) for f in json.loads(p.read_text())["frames"]) for p in (out, kept)]
    assert count == [5, 6]  # 2 people in each of 3 frames; one frame lists the same person first in every camera
    assert json.loads(kept.read_text())["settings"]["pipeline_config"]["drop_implausible"] is False


def test_min_joints_keeps_people_seen_in_part_with_the_limb_check_on(tmp_path, capsys):
    """The same cut: --min-joints 3 keeps the person of 3 triangulated joints (the limb check still runs), the
    default 4 does not; 0 and 16 are refused."""
    calib, dets = _recording(tmp_path, frames=3)
    for f in _camera_files(dets):
        entries = json.loads(f.read_text())
        first = {}
        for e in entries:
            first.setdefault(e["image_id"], e)
        for e in first.values():
            kp = e["keypoints"]
            for j in range(17):
                if j not in (5, 6, 11):
                    kp[3 * j: 3 * j + 3] = [0.0, 0.0, 0.0]
        f.write_text(json.dumps(entries))
    out = tmp_path / "c.json"
    assert _predict(calib, dets, out, "--method", "mvpose", "--min-joints", "3") == 0
    doc = json.loads(out.read_text())
    assert sum(len(f["people"]) for f in doc["frames"]) == 6
    assert min(sum(j is not None for j in p["joints"]) for f in doc["frames"] for p in f["people"]) == 3
    assert doc["settings"]["pipeline_config"]["anatomy"]["min_visible_joints"] == 3
    assert doc["settings"]["pipeline_config"]["drop_implausible"] is True
    for bad in ("0", "16"):
        assert _predict(calib, dets, tmp_path / "d.json", "--min-joints", bad) == 2
        assert "--min-joints must be an integer in 1..15" in capsys.readouterr().err


def test_predict_help_states_the_prediction_filter_default(capsys):
    from dispose.pipeline.methods import PREDICTION_MIN_VISIBLE_JOINTS
    with pytest.raises(SystemExit):
        main(["predict", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {PREDICTION_MIN_VISIBLE_JOINTS})" in text
    assert f"fewer than --min-joints (default {PREDICTION_MIN_VISIBLE_JOINTS}) triangulated joints" in text
