"""Resumable `dispose predict`: finished frames saved in parts, an interrupted run continued, and
the settings of a resume checked (dispose.pipeline.resumable)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from coco_helpers import predict_from_coco_folder, predict_on_coco_folder, write_coco_folder

import dispose.cli.predict as predict_cli
from dispose.data.frames import Frame
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline import resumable
from dispose.pipeline.output import FramePrediction, read_predictions, write_predictions
from dispose.pipeline.resumable import ResumableRun, partial_folder

SETTINGS = {"min_score": 0.0, "files": [["calibration", 10, 1]]}


def _pred(frame: int) -> FramePrediction:
    rng = np.random.default_rng(frame)
    valid = np.ones((2, 15), bool)
    valid[1, 7] = False  # a joint that was not triangulated: null in the file
    return FramePrediction(frame, rng.normal(0, 500, (2, 15, 3)), rng.uniform(0, 1, 2), valid)


def _frames(indices) -> list[Frame]:
    base = generate_frames(SceneConfig(num_people=(1, 1), num_views=2, seed=0), 1)[0]
    return [Frame(index=i, cameras=base.cameras, views=base.views) for i in indices]


@pytest.fixture
def save_every_chunk(monkeypatch):
    monkeypatch.setattr(resumable, "PART_SECONDS", 0.0)


def test_saved_parts_resume_and_give_the_same_file(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    run = ResumableRun.open(out, "m", SETTINGS)
    assert run.saved == 0 and not partial_folder(out).exists()  # nothing written before a frame is done
    run.add([_pred(0), _pred(1)])
    run.add([_pred(2)])
    assert sorted(p.name for p in partial_folder(out).iterdir()) == ["part_000000.json", "part_000001.json",
                                                                     "run.json"]
    again = ResumableRun.open(out, "m", SETTINGS)  # a later run of the same command
    frames = _frames(range(5))
    assert [f.index for f in again.todo(frames)] == [3, 4]
    again.add([_pred(3), _pred(4)])
    assert again.finish(out, frames) == 0
    assert not partial_folder(out).exists()
    write_predictions(tmp_path / "ref.json", [_pred(i) for i in range(5)], "m")
    assert out.read_bytes() == (tmp_path / "ref.json").read_bytes()
    back = again.saved_predictions(frames[:2])
    assert [p.frame for p in back] == [0, 1] and not back[1].valid[1, 7]


def test_parts_are_saved_by_count_and_time(tmp_path, monkeypatch):
    out = tmp_path / "poses.json"
    monkeypatch.setattr(resumable, "PART_FRAMES", 3)
    run = ResumableRun.open(out, "m", SETTINGS)
    run.add([_pred(0), _pred(1)])  # fewer than PART_FRAMES, within PART_SECONDS: kept in memory
    assert not partial_folder(out).exists()
    run.add([_pred(2)])
    assert (partial_folder(out) / "part_000000.json").is_file()
    monkeypatch.setattr(resumable, "PART_SECONDS", 0.0)
    run.add([_pred(3)])
    assert (partial_folder(out) / "part_000001.json").is_file()


def test_a_resume_with_other_settings_or_changed_files_is_refused(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    ResumableRun.open(out, "m", SETTINGS).add([_pred(0)])
    with pytest.raises(DisposeInputError, match="min_score was 0.0, this run has 0.3") as e:
        ResumableRun.open(out, "m", {**SETTINGS, "min_score": 0.3})
    assert "--no-resume" in str(e.value)
    with pytest.raises(DisposeInputError, match="method was 'm', this run has 'other'"):
        ResumableRun.open(out, "other", SETTINGS)
    with pytest.raises(DisposeInputError, match="calibration changed since the saved frames were predicted") as e:
        ResumableRun.open(out, "m", {**SETTINGS, "files": [["calibration", 11, 1]]}, flags={"files": "--detections"})
    assert "--detections" in str(e.value) and "--no-resume" in str(e.value)
    with pytest.raises(DisposeInputError, match="a.json changed"):  # a file added
        ResumableRun.open(out, "m", {**SETTINGS, "files": [["calibration", 10, 1], ["a.json", 1, 1]]})
    stored = {**SETTINGS, "files": [["calibration", 10, 1], ["b.json", 1, 1]]}
    ResumableRun.open(tmp_path / "c.json", "m", stored).add([_pred(0)])
    with pytest.raises(DisposeInputError, match="b.json changed"):
        ResumableRun.open(tmp_path / "c.json", "m", {**stored, "files": [["calibration", 10, 1], ["b.json", 2, 1]]})
    fresh = ResumableRun.open(out, "other", SETTINGS, resume=False)  # --no-resume: starts over
    assert fresh.saved == 0 and not partial_folder(out).exists()


def test_foreign_or_damaged_folders_are_errors_that_name_the_file(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    partial_folder(out).mkdir()
    (partial_folder(out) / "notes.txt").write_text("mine")
    for resume in (True, False):  # never deleted, not even by --no-resume
        with pytest.raises(DisposeInputError, match="not the folder of an interrupted dispose predict run"):
            ResumableRun.open(out, "m", SETTINGS, resume=resume)
    assert (partial_folder(out) / "notes.txt").is_file()
    out2 = tmp_path / "b.json"
    ResumableRun.open(out2, "m", SETTINGS).add([_pred(0)])
    part = partial_folder(out2) / "part_000000.json"
    part.write_text(part.read_text()[:50])
    with pytest.raises(DisposeInputError, match="part_000000.json") as e:
        ResumableRun.open(out2, "m", SETTINGS)
    assert "--no-resume" in str(e.value)


def test_saved_frames_of_another_range_are_kept(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    ResumableRun.open(out, "m", SETTINGS).add([_pred(i) for i in range(4)])
    run = ResumableRun.open(out, "m", SETTINGS)
    assert run.todo(_frames([1, 2])) == []
    assert run.finish(out, _frames([1, 2])) == 2  # frames 0 and 3 stay for a run over them
    assert [p.frame for p in read_predictions(out)] == [1, 2]
    assert ResumableRun.open(out, "m", SETTINGS).saved == 4


def test_interrupted_predict_continues_where_it_stopped(tmp_path, monkeypatch, capsys, save_every_chunk):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=4), 6)
    ref = tmp_path / "ref"
    ref.mkdir()
    assert predict_from_coco_folder(ref, frames, "mvpose") == 0
    real_run_spec = predict_cli.run_spec

    def interrupted_run_spec(*args, on_chunk, **kw):
        seen = []

        def stop_after_two(preds):
            on_chunk(preds)
            seen.extend(preds)
            if len(seen) >= 2:
                raise KeyboardInterrupt
        return real_run_spec(*args, on_chunk=stop_after_two, **kw)

    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    write_coco_folder(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    err = capsys.readouterr().err
    assert "2 of 6 frames are saved in" in err and "run the same command again" in err
    assert not (tmp_path / "poses.json").exists()
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 0
    assert "resuming: 2 of 6 frames were saved" in capsys.readouterr().out
    assert (tmp_path / "poses.json").read_bytes() == (ref / "poses.json").read_bytes()
    assert not partial_folder(tmp_path / "poses.json").exists()
    # an edited detection file: the saved frames no longer match it
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    write_coco_folder(tmp_path, frames)
    capsys.readouterr()
    assert predict_on_coco_folder(tmp_path, "mvpose") == 2
    err = capsys.readouterr().err
    assert "calibration, ring_00.json, ring_01.json and 1 more changed since the saved frames were predicted" in err
    assert "--detections" in err


def test_predict_refuses_to_resume_with_another_method(tmp_path, monkeypatch, capsys, save_every_chunk):
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=5), 3)
    real_run_spec = predict_cli.run_spec

    def interrupted_run_spec(*args, on_chunk, **kw):
        def stop(preds):
            on_chunk(preds)
            raise KeyboardInterrupt
        return real_run_spec(*args, on_chunk=stop, **kw)

    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    write_coco_folder(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--min-score", "0.1")) == 2
    assert "min_score was 0.0, this run has 0.1" in capsys.readouterr().err
    assert predict_on_coco_folder(tmp_path, "triangulate") == 2
    err = capsys.readouterr().err
    assert "method was 'mvpose', this run has 'triangulate'" in err and "--no-resume" in err
    assert predict_on_coco_folder(tmp_path, "triangulate", ("--no-resume",)) == 0
    doc = json.loads((tmp_path / "poses.json").read_text())
    assert doc["method"] == "triangulate" and len(doc["frames"]) == 3
