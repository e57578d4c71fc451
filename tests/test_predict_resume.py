"""Resumable `dispose predict`: finished frames saved in parts, an interrupted run continued, and
the settings of a resume checked (dispose.pipeline.resumable)."""
from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

from coco_helpers import (predict_from_coco_folder, predict_on_coco_folder, run_spec_interrupted_after,
                          write_coco_folder)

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


def _saved(out, frames, settings=SETTINGS, method="m") -> None:
    """An earlier run that saved the predictions of these frame indices and was stopped."""
    with ResumableRun.open(out, method, settings) as run:
        run.add([_pred(i) for i in frames])


def test_saved_parts_resume_and_give_the_same_file(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    with ResumableRun.open(out, "m", SETTINGS) as run:
        assert run.saved == 0 and sorted(p.name for p in partial_folder(out).iterdir()) == ["lock", "run.json"]
        run.add([_pred(0), _pred(1)])
        run.add([_pred(2)])
        assert sorted(p.name for p in partial_folder(out).iterdir()) == ["lock", "part_000000.json",
                                                                         "part_000001.json", "run.json"]
    with ResumableRun.open(out, "m", SETTINGS) as again:  # a later run of the same command
        frames = _frames(range(5))
        assert [f.index for f in again.todo(frames)] == [3, 4]
        again.add([_pred(3), _pred(4)])
        back = again.saved_predictions(frames[:2])
        assert again.finish(out, frames, extra_settings={"pipeline_config": {"k": 1}}) == 0
    assert not partial_folder(out).exists()
    write_predictions(tmp_path / "ref.json", [_pred(i) for i in range(5)], "m", frames[0].cameras.names,
                      settings={**SETTINGS, "pipeline_config": {"k": 1}})
    assert out.read_bytes() == (tmp_path / "ref.json").read_bytes()
    assert [p.frame for p in back] == [0, 1] and not back[1].valid[1, 7]


def test_parts_are_saved_by_count_and_time(tmp_path, monkeypatch):
    out = tmp_path / "poses.json"
    monkeypatch.setattr(resumable, "PART_FRAMES", 3)
    with ResumableRun.open(out, "m", SETTINGS) as run:
        run.add([_pred(0), _pred(1)])  # fewer than PART_FRAMES, within PART_SECONDS: kept in memory
        assert not (partial_folder(out) / "part_000000.json").exists()
        run.add([_pred(2)])
        assert (partial_folder(out) / "part_000000.json").is_file()
        monkeypatch.setattr(resumable, "PART_SECONDS", 0.0)
        run.add([_pred(3)])
        assert (partial_folder(out) / "part_000001.json").is_file()


def test_a_second_run_on_the_same_output_is_refused_while_one_runs(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    with ResumableRun.open(out, "m", SETTINGS) as first:
        first.add([_pred(0)])
        for resume in (True, False):  # --no-resume must not delete the running one's parts either
            with pytest.raises(DisposeInputError, match="another dispose predict is writing this output"):
                ResumableRun.open(out, "other", SETTINGS, resume=resume)
        assert (partial_folder(out) / "part_000000.json").is_file()
    with ResumableRun.open(out, "m", SETTINGS) as later:  # free again once the first one stopped
        assert later.saved == 1


def test_a_resume_with_other_settings_or_changed_files_is_refused(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    _saved(out, [0])
    with pytest.raises(DisposeInputError, match="min_score 0.0 there, 0.3 now") as e:
        ResumableRun.open(out, "m", {**SETTINGS, "min_score": 0.3})
    assert "--no-resume" in str(e.value)
    with pytest.raises(DisposeInputError, match="method 'm' there, 'other' now"):
        ResumableRun.open(out, "other", SETTINGS)
    with pytest.raises(DisposeInputError, match="cameras not set there, 'a,b' now"):
        ResumableRun.open(out, "m", {**SETTINGS, "cameras": "a,b"})
    with pytest.raises(DisposeInputError, match="predicted from: calibration changed") as e:
        ResumableRun.open(out, "m", {**SETTINGS, "files": [["calibration", 11, 1]]}, flags={"files": "--calibration"})
    assert "--calibration" in str(e.value) and "--no-resume" in str(e.value)
    with pytest.raises(DisposeInputError, match="a.json added"):
        ResumableRun.open(out, "m", {**SETTINGS, "files": [["calibration", 10, 1], ["a.json", 1, 1]]})
    stored = {**SETTINGS, "files": [["calibration", 10, 1], ["b.json", 1, 1]]}
    _saved(tmp_path / "c.json", [0], stored)
    with pytest.raises(DisposeInputError, match="b.json changed"):
        ResumableRun.open(tmp_path / "c.json", "m", {**stored, "files": [["calibration", 10, 1], ["b.json", 2, 1]]})
    with pytest.raises(DisposeInputError, match="b.json removed"):
        ResumableRun.open(tmp_path / "c.json", "m", {**stored, "files": [["calibration", 10, 1]]})
    with ResumableRun.open(out, "other", SETTINGS, resume=False) as fresh:  # --no-resume: starts over
        assert fresh.saved == 0 and not (partial_folder(out) / "part_000000.json").exists()


def test_foreign_or_damaged_folders_are_errors_that_name_the_file(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    partial_folder(out).mkdir()
    (partial_folder(out) / "notes.txt").write_text("mine")
    for resume in (True, False):  # never deleted, not even by --no-resume
        with pytest.raises(DisposeInputError, match="not the folder of an interrupted dispose predict run"):
            ResumableRun.open(out, "m", SETTINGS, resume=resume)
    assert (partial_folder(out) / "notes.txt").is_file()
    out2 = tmp_path / "b.json"
    part = partial_folder(out2) / "part_000000.json"
    for damage in ("truncated", '{"frames": "x"}', "{}", '{"frames": [{"frame": 300}]}',
                   '{"frames": [{"frame": "abc", "people": []}]}',
                   '{"frames": [{"frame": 1, "people": [{"score": 1, "joints": [[1, 2]] + [null] * 14}]}]}'):
        _saved(out2, [0])
        part.write_text(part.read_text()[:50] if damage == "truncated" else damage)
        with pytest.raises(DisposeInputError, match="part_000000.json") as e:
            ResumableRun.open(out2, "m", SETTINGS)
        assert "--no-resume" in str(e.value) and "delete this part file" in e.value.fix
        ResumableRun.open(out2, "m", SETTINGS, resume=False).close()
    _saved(out2, [0])  # one damaged part among good ones: deleting it alone keeps the others' frames
    with ResumableRun.open(out2, "m", SETTINGS) as run:
        run.add([_pred(1)])
    (partial_folder(out2) / "part_000001.json").write_text("truncated")
    with pytest.raises(DisposeInputError, match="part_000001.json"):
        ResumableRun.open(out2, "m", SETTINGS)
    (partial_folder(out2) / "part_000001.json").unlink()
    with ResumableRun.open(out2, "m", SETTINGS) as run:
        assert [f.index for f in run.todo(_frames(range(2)))] == [1]


def test_saved_frames_of_another_range_are_kept_and_user_files_too(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    _saved(out, range(4))
    with ResumableRun.open(out, "m", SETTINGS) as run:
        assert run.todo(_frames([1, 2])) == []
        assert run.finish(out, _frames([1, 2])) == 2  # frames 0 and 3 stay for a run over them
    assert [p.frame for p in read_predictions(out)] == [1, 2]
    (partial_folder(out) / "notes.txt").write_text("mine")
    with ResumableRun.open(out, "m", SETTINGS) as run:
        assert run.saved == 4
        with pytest.warns(UserWarning, match=r"holds files that are not dispose's \(notes.txt\)"):
            assert run.finish(out, _frames(range(4))) == 0
    # only the run's own files go; the lock file stays as the folder's mark, so a later run may use it
    assert sorted(p.name for p in partial_folder(out).iterdir()) == ["lock", "notes.txt"]
    with ResumableRun.open(out, "other", SETTINGS) as later:
        assert later.saved == 0


def test_frames_stay_in_memory_when_parts_cannot_be_written(tmp_path, monkeypatch, save_every_chunk):
    out = tmp_path / "poses.json"

    def full_disk(path, text):
        raise OSError(28, "No space left on device")
    with ResumableRun.open(out, "m", SETTINGS) as run:
        monkeypatch.setattr(resumable, "atomic_write_text", full_disk)
        with pytest.warns(UserWarning, match=r"cannot save finished frames .*No space left"):
            run.add([_pred(0)])
        run.add([_pred(1)])  # warned once; kept in memory
        monkeypatch.undo()
        assert run.finish(out, _frames([0, 1])) == 0
    assert [p.frame for p in read_predictions(out)] == [0, 1]


def test_an_interruption_before_any_frame_leaves_nothing_behind(tmp_path):
    out = tmp_path / "poses.json"
    run = ResumableRun.open(out, "m", SETTINGS)
    run.abandon()
    assert not partial_folder(out).exists()
    assert "nothing was saved" in str(resumable.PredictionInterrupted(0, 5, partial_folder(out)))


def test_interrupted_predict_continues_where_it_stopped(tmp_path, monkeypatch, capsys, save_every_chunk):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=4), 6)
    ref = tmp_path / "ref"
    ref.mkdir()
    assert predict_from_coco_folder(ref, frames, "mvpose") == 0
    real_run_spec = predict_cli.run_spec
    interrupted_run_spec = run_spec_interrupted_after(real_run_spec, 2)
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    write_coco_folder(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    err = capsys.readouterr().err
    assert "2 of 6 frames are saved in" in err and "run the same command again" in err
    assert not (tmp_path / "poses.json").exists()
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 0
    assert "resuming: 2 of 6 frames were saved" in capsys.readouterr().out
    resumed, whole = (json.loads((d / "poses.json").read_text()) for d in (tmp_path, ref))
    # the same file but for the record of the input files' places and times
    assert resumed["settings"]["pipeline_config"] == whole["settings"]["pipeline_config"]
    assert resumed["settings"]["calibration"] == str((tmp_path / "calib.json").resolve())
    assert {**resumed, "settings": None} == {**whole, "settings": None}
    assert not partial_folder(tmp_path / "poses.json").exists()
    # an edited detection file: the saved frames no longer match it
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    write_coco_folder(tmp_path, frames)
    capsys.readouterr()
    assert predict_on_coco_folder(tmp_path, "mvpose") == 2
    err = capsys.readouterr().err
    assert "differ from those the saved frames were predicted from: calib.json changed" in err
    assert "--calibration" in err
    (tmp_path / "poses.json.partial" / "run.json").unlink()  # (start over; now only a detection file is edited)
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--no-resume",)) == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    det = tmp_path / "dets" / "ring_01.json"
    det.write_text(det.read_text() + " ")
    (tmp_path / "dets" / "README.md").write_text("not read by dispose")  # files the reader ignores do not count
    capsys.readouterr()
    assert predict_on_coco_folder(tmp_path, "mvpose") == 2
    err = capsys.readouterr().err
    assert "predicted from: ring_01.json changed" in err and "--detections" in err


def test_predict_refuses_to_resume_with_another_method(tmp_path, monkeypatch, capsys, save_every_chunk):
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=5), 3)
    real_run_spec = predict_cli.run_spec
    interrupted_run_spec = run_spec_interrupted_after(real_run_spec, 1)  # after the first chunk
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    write_coco_folder(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--min-score", "0.1")) == 2
    assert "min_score 0.0 there, 0.1 now" in capsys.readouterr().err
    assert predict_on_coco_folder(tmp_path, "triangulate") == 2
    err = capsys.readouterr().err
    assert "method 'mvpose' there, 'triangulate' now" in err and "--no-resume" in err
    # the same settings spelled otherwise are the same run: every camera named, the shipped checkpoint
    capsys.readouterr()
    monkeypatch.setattr(predict_cli, "run_spec", interrupted_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--cameras", "ring_00,ring_01,ring_02")) == 130
    assert "resuming: 1 of 3 frames" in capsys.readouterr().out
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "triangulate", ("--no-resume",)) == 0
    doc = json.loads((tmp_path / "poses.json").read_text())
    assert doc["method"] == "triangulate" and len(doc["frames"]) == 3


def test_no_resume_keeps_the_saved_frames_when_reading_fails(tmp_path, monkeypatch, capsys, save_every_chunk):
    """--no-resume deletes an interrupted run's frames only once the detections are read: a reading that
    fails (here a damaged detection file) leaves them for a later resume."""
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=5), 3)
    real_run_spec = predict_cli.run_spec
    monkeypatch.setattr(predict_cli, "run_spec", run_spec_interrupted_after(real_run_spec, 1))
    write_coco_folder(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    saved = sorted(p.name for p in partial_folder(tmp_path / "poses.json").iterdir())
    det = tmp_path / "dets" / "ring_01.json"
    good, stat = det.read_text(), det.stat()
    det.write_text("[{")
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--no-resume",)) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert sorted(p.name for p in partial_folder(tmp_path / "poses.json").iterdir()) == saved
    det.write_text(good)  # the file put back as it was (bytes and time): the kept frames resume
    os.utime(det, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    assert predict_on_coco_folder(tmp_path, "mvpose") == 0
    assert "resuming: 1 of 3 frames" in capsys.readouterr().out


def test_predict_interrupted_before_any_frame_says_so_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=6), 2)

    def stopped_at_once(*args, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(predict_cli, "run_spec", stopped_at_once)
    assert predict_from_coco_folder(tmp_path, frames, "mvpose") == 130
    assert "interrupted: before any frame was finished; nothing was saved" in capsys.readouterr().err
    assert not partial_folder(tmp_path / "poses.json").exists()


def test_a_run_that_saved_nothing_does_not_block_the_next(tmp_path):
    out = tmp_path / "poses.json"
    with pytest.raises(RuntimeError):  # e.g. a checkpoint that does not load: nothing is left behind
        with ResumableRun.open(out, "m", {**SETTINGS, "checkpoint": "/typo.safetensors"}):
            raise RuntimeError("no such checkpoint")
    assert not partial_folder(out).exists()
    ResumableRun.open(out, "m", {**SETTINGS, "checkpoint": "/typo.safetensors"}).close()  # as after kill -9
    with ResumableRun.open(out, "other", SETTINGS) as run:  # other settings, but no frame was saved: start over
        assert run.saved == 0
    assert '"other"' in (partial_folder(out) / "run.json").read_text()


def test_damaged_run_descriptions_and_code_changes_are_named(tmp_path, save_every_chunk):
    out = tmp_path / "poses.json"
    _saved(out, [0], {**SETTINGS, "code": "abc"})
    with pytest.raises(DisposeInputError, match="predicted by another version of dispose") as e:
        ResumableRun.open(out, "m", {**SETTINGS, "code": "def"})
    assert "--no-resume" in str(e.value) and "abc" not in str(e.value)
    for settings in ('"x"', "null"):
        doc = (partial_folder(out) / "run.json").read_text()
        (partial_folder(out) / "run.json").write_text(doc.replace('"settings": {', f'"settings": {settings}, "x": {{'))
        with pytest.raises(DisposeInputError, match="no settings or method") as e:
            ResumableRun.open(out, "m", SETTINGS)
        assert "--no-resume" in str(e.value)
        ResumableRun.open(out, "m", SETTINGS, resume=False).close()
        _saved(out, [0])


def test_an_interruption_after_a_failed_save_says_frames_were_lost(tmp_path):
    text = str(resumable.PredictionInterrupted(0, 5, tmp_path, unsaved=3))
    assert "nothing was saved" in text and "3 finished frames could not be saved" in text


def test_a_killed_runs_temporary_files_are_removed_by_the_next(tmp_path, save_every_chunk):
    """kill -9 inside an atomic write left .<name>.<random>.tmp files that nothing removed, and the folder's
    own temporary part was then called a file that is not dispose's."""
    out = tmp_path / "poses.json"
    _saved(out, [0, 1])
    (partial_folder(out) / ".part_000001.json.mytpk6ba.tmp").write_text("{")
    (tmp_path / ".poses.json.8vtuqn0p.tmp").write_text("{")
    (tmp_path / ".other.json.1234abcd.tmp").write_text("{")  # another file's: not this run's to remove
    (tmp_path / ".tmp-mystuff").mkdir()  # a user's folder and file beside --out
    (tmp_path / ".tmp-notes").write_text("mine")
    with ResumableRun.open(out, "m", SETTINGS) as run:
        frames = _frames(range(3))
        run.add([_pred(2)])
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no "files that are not dispose's"
            assert run.finish(out, frames) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.json.1234abcd.tmp", ".tmp-mystuff", ".tmp-notes",
                                                          "poses.json"]
    _saved(out, [0])
    (partial_folder(out) / ".scratch.tmp").write_text("mine")  # a user's file in the folder: named and kept
    with ResumableRun.open(out, "m", SETTINGS) as run:
        with pytest.warns(UserWarning, match="not dispose's"):
            run.finish(out, _frames(range(1)))
    assert sorted(p.name for p in partial_folder(out).iterdir()) == [".scratch.tmp", "lock"]
