"""`dispose pseudo-label`: resuming only with the same settings, frame ranges, and its input errors."""
from __future__ import annotations

import json

import pytest

from dispose.cli.main import main
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.solvers.pseudo_labels import read_pseudo_labels


def _label(out, *extra: str) -> int:
    return main(["pseudo-label", "--data", "synthetic", "--solver", "mvpose", "--out", str(out), *extra])


def _error(capsys) -> str:
    return capsys.readouterr().err


@pytest.mark.parametrize("changed, flag", [(["--solver", "compose"], "--solver"),
                                           (["--simulate-detections", "2"], "--simulate-detections")])
def test_resume_with_other_settings_is_refused(tmp_path, capsys, changed, flag):
    out = tmp_path / "pl"
    assert _label(out, "--frames", "0:2", "--simulate-detections", "1") == 0
    # argparse keeps a repeated flag's last value: `changed` overrides the first run's setting
    assert _label(out, "--frames", "0:3", "--simulate-detections", "1", *changed) == 2
    err = _error(capsys)
    assert f"field '{flag}'" in err and "--no-resume" in err and "another --out" in err
    assert read_pseudo_labels(out).frame_index.tolist() == [0, 1]  # nothing was added
    assert _label(out, "--frames", "0:3", "--simulate-detections", "1", "--no-resume", *changed) == 0
    assert read_pseudo_labels(out).frame_index.tolist() == [0, 1, 2]


def test_resume_records_the_run_settings(tmp_path, capsys):
    out = tmp_path / "pl"
    assert _label(out, "--frames", "0:2", "--simulate-detections", "0") == 0
    assert _label(out, "--frames", "0:3") == 0  # the default synthetic seed is 0: same labels, resumed
    assert "2 already done" in capsys.readouterr().out
    run = read_pseudo_labels(out).config["run"]
    assert run["solver"] == "mvpose" and run["dataset"] == "synthetic" and run["simulate_detections"] == 0
    assert run["solver_config"] and run["source"]["scene"]["seed"] == 0


def test_resume_of_a_folder_without_run_settings_is_refused(tmp_path, capsys):
    out = tmp_path / "pl"
    assert _label(out, "--frames", "0:2") == 0
    index = json.loads((out / "index.json").read_text())
    del index["config"]["run"]  # as written before the run settings were recorded
    (out / "index.json").write_text(json.dumps(index))
    assert _label(out, "--frames", "0:3") == 2
    err = _error(capsys)
    assert "field '--out'" in err and "older dispose" in err and "--no-resume" in err
    assert _label(out, "--frames", "0:3", "--no-resume") == 0


def test_synthetic_frames_are_frame_indices(tmp_path):
    out = tmp_path / "pl"
    assert _label(out, "--frames", "100:103") == 0
    labels = read_pseudo_labels(out)
    assert labels.frame_index.tolist() == [100, 101, 102]
    drawn = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=0), 103)[100:]
    assert labels.det_count.tolist() == [[len(v.poses) for v in f.views] for f in drawn]


@pytest.mark.parametrize("frames", ["5:0", "3:3", "-2:3"])
def test_empty_or_negative_range_names_frames(tmp_path, capsys, frames):
    assert _label(tmp_path / "pl", f"--frames={frames}") == 2
    assert "field '--frames'" in _error(capsys)
    assert not (tmp_path / "pl").exists()


def test_missing_data_folder_names_data(tmp_path, capsys):
    assert main(["pseudo-label", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "pl")]) == 2
    err = _error(capsys)
    assert "field '--data'" in err and "not found" in err and "--simulate-detections" not in err


def test_folder_of_unknown_kind_names_data(tmp_path, capsys):
    assert main(["pseudo-label", "--data", str(tmp_path), "--out", str(tmp_path / "pl")]) == 2
    assert "field '--data'" in _error(capsys)


def test_no_frames_gives_the_cli_message(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["pseudo-label", "--data", str(empty), "--dataset", "panoptic", "--simulate-detections", "1",
                 "--out", str(tmp_path / "pl")]) == 2
    err = _error(capsys)
    assert "no frames" in err and "field '--data'" in err and "pass at least one Frame" not in err


@pytest.mark.parametrize("extra, field", [(["--dataset", "shelf"], "--dataset"),
                                          (["--simulate-detections", "-1"], "--simulate-detections")])
def test_inconsistent_flags_are_refused(tmp_path, capsys, extra, field):
    assert _label(tmp_path / "pl", "--frames", "0:2", *extra) == 2
    assert f"field '{field}'" in _error(capsys)


def test_simulated_detections_on_shelf_are_refused(data_root, tmp_path, capsys):
    assert main(["pseudo-label", "--data", str(data_root / "shelf"), "--simulate-detections", "1",
                 "--frames", "300:302", "--out", str(tmp_path / "pl")]) == 2
    assert "field '--simulate-detections'" in _error(capsys)


def test_out_is_a_file(tmp_path, capsys):
    (tmp_path / "f.json").write_text("{}")
    assert _label(tmp_path / "f.json", "--frames", "0:2", "--no-resume") == 2
    assert "field '--out'" in _error(capsys)


def test_a_recording_whose_calibration_has_no_image_sizes_takes_image_size(data_root, tmp_path, capsys):
    shelf = data_root / "shelf"
    rec = ["--calibration", str(shelf / "calibration_shelf.json"), "--detections", str(shelf / "openpose_body25"),
           "--frames", "0:2"]
    assert main(["pseudo-label", *rec, "--out", str(tmp_path / "a")]) == 2
    assert "field '--image-size'" in capsys.readouterr().err
    assert main(["pseudo-label", *rec, "--image-size", "1032x776", "--out", str(tmp_path / "b")]) == 0
    run = json.loads((tmp_path / "b" / "index.json").read_text())["config"]["run"]
    assert run["data"]["image_size"] == [1032, 776]
    assert main(["pseudo-label", "--data", "synthetic", "--image-size", "1032x776", "--out", str(tmp_path / "c")]) == 2
    assert "--image-size applies to a recording" in capsys.readouterr().err
    for flag, value in (("--first-frame", "300"), ("--cameras", "0,1"), ("--min-score", "0.3"), ("--setup", "CMU0")):
        assert main(["pseudo-label", "--data", "synthetic", flag, value, "--out", str(tmp_path / "d")]) == 2
        assert f"{flag} applies to a recording" in capsys.readouterr().err


def test_a_recording_range_beyond_its_body25_files_names_the_files_range(data_root, tmp_path, capsys):
    shelf = data_root / "shelf"
    rec = ["--calibration", str(shelf / "calibration_shelf.json"), "--detections", str(shelf / "openpose_body25"),
           "--image-size", "1032x776", "--out", str(tmp_path / "a")]
    assert main(["pseudo-label", *rec, "--frames", "400:430"]) == 2
    err = capsys.readouterr().err
    assert "no frame with detections in --frames 400:430 (the files hold frames 0..300)" in err
    assert "--first-frame" in err
    assert main(["pseudo-label", *rec, "--frames", "300:302"]) == 0
    out = capsys.readouterr().out
    assert "--frames 300:302: 1 of its 2 frames have detections (300..300); BODY25 files number" in out


def test_a_resume_with_another_recording_setting_names_its_flag(data_root, tmp_path, capsys):
    """Each stored setting of a recording names the flag that sets it (not --data), with the values as
    the flags write them; no --cameras reads as all cameras."""
    shelf = data_root / "shelf"
    rec = ["pseudo-label", "--calibration", str(shelf / "calibration_shelf.json"), "--detections",
           str(shelf / "openpose_body25"), "--first-frame", "300", "--out", str(tmp_path / "pl")]
    assert main([*rec, "--image-size", "1032x776", "--frames", "300:302"]) == 0
    capsys.readouterr()
    cases = [(["--image-size", "1032x777"], "--image-size",
              "(--image-size 1032x776), this run has --image-size 1032x777"),
             (["--image-size", "1032x776", "--cameras", "0,1"], "--cameras",
              "(all cameras), this run has --cameras 0,1")]
    for extra, flag, text in cases:
        assert main([*rec, "--frames", "300:303", *extra]) == 2
        err = _error(capsys)
        assert f"field '{flag}'" in err and text in err and "field '--data'" not in err, extra
    # a resume's counts are those of the frames labelled now, and it says so
    assert main([*rec, "--image-size", "1032x776", "--frames", "300:303"]) == 0
    out = capsys.readouterr().out
    assert "labelled 1 frame (2 already done)" in out
    assert "people (the 1 frame labelled now): " in out and "people per frame (the 1 frame labelled now): " in out


def test_stored_recording_settings_read_as_their_flags():
    from dispose.cli.pseudo_label import _flag_text
    from dispose.solvers.pseudo_label_format import NOT_RECORDED
    assert _flag_text("cameras", []) == _flag_text("cameras", NOT_RECORDED) == "all cameras"
    assert _flag_text("cameras", ["0", "3"]) == "--cameras 0,3"
    assert _flag_text("image_size", NOT_RECORDED) == "no --image-size (the calibration's image sizes)"
    assert _flag_text("first_frame", NOT_RECORDED) == "no --first-frame (default 0)"
    assert _flag_text("min_score", 0.3) == "--min-score 0.3"


def test_an_out_folder_that_cannot_be_written_is_refused_before_labelling(tmp_path, capsys, monkeypatch):
    """A read-only --out (e.g. a read-only file system, which os.access may not see for every user) fails
    up front naming --out and the folder, not later naming a temporary file."""
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(30, "Read-only file system")
    out = tmp_path / "pl"
    out.mkdir()
    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    assert _label(out, "--frames", "0:2") == 2
    captured = capsys.readouterr()
    assert f"{out}: field '--out': the folder cannot be written" in captured.err and "writing" not in captured.out
    assert not any(out.iterdir())
    monkeypatch.undo()
    from dispose.cli.common import can_create_in, check_output_dir
    assert can_create_in(out) and check_output_dir(out, "--out") == out and not any(out.iterdir())  # no probe left


def test_labels_of_another_dispose_version_are_not_resumed(tmp_path, capsys):
    """The labels record the dispose version and code digest, as predict's saved frames do."""
    out = tmp_path / "pl"
    assert _label(out, "--frames", "0:2") == 0
    index = json.loads((out / "index.json").read_text())
    assert index["config"]["run"]["dispose"] and len(index["config"]["run"]["code"]) >= 16
    index["config"]["run"]["code"] = "0" * 16  # as labelled by another version of the code
    (out / "index.json").write_text(json.dumps(index))
    capsys.readouterr()
    assert _label(out, "--frames", "0:3") == 2
    err = _error(capsys)
    assert "another version of dispose" in err and "--no-resume" in err
