"""Long recordings: the COCO reader's whole-file path gives what the entry-by-entry one gives (results,
warnings, errors), ``index_range``, the prediction file's vectorised rounding, the tracker's merged distances,
and ``dispose predict``'s progress lines and early resume check."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from coco_helpers import predict_on_coco_folder, run_spec_interrupted_after, write_coco_folder

import dispose.cli.predict as predict_cli
from dispose.data import coco
from dispose.data.coco import read_coco_detections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline import resumable
from dispose.pipeline.output import (FramePrediction, _rounded, as_written, frame_entry, frames_from_entries,
                                     read_predictions, write_predictions)
from dispose.solvers.tracking import pose_distances


def _entry(rng, frame, **extra):
    kps = np.stack([rng.uniform(1, 1900, 17), rng.uniform(1, 1000, 17), rng.uniform(0.1, 1, 17)], 1)
    return {"image_id": frame, "category_id": 1, "keypoints": [round(float(x), 3) for x in kps.ravel()],
            "score": round(float(rng.uniform(0.05, 1)), 4), **extra}


def _files(rng, n=40):
    """Camera files of every kind the whole-file path takes: no score, other keys, other categories, null /
    NaN / (0, 0) keypoints, negative / above-one / integer scores, several entries per frame, gaps."""
    plain = [_entry(rng, f) for f in range(n) for _ in range(int(rng.integers(0, 4)))]
    odd = []
    for k in range(n):
        e = _entry(rng, int(rng.integers(0, 3 * n)))
        kind = k % 9
        if kind == 0:
            del e["score"]
        elif kind == 1:
            e["person_id"] = k
        elif kind == 2:
            e["category_id"] = 2
        elif kind == 3:
            e["keypoints"][3 * 4] = None
            e["keypoints"][3 * 6 + 1] = float("nan")
        elif kind == 4:
            e["keypoints"][3 * 7:3 * 7 + 2] = [0, 0]
        elif kind == 5:
            e["score"] = -0.5
        elif kind == 6:
            e["score"] = 3
        elif kind == 7:
            e["keypoints"] = [int(x) for x in e["keypoints"]]
        odd.append(e)
    return {"a": plain, "b": odd, "c": [e for e in odd if "score" in e] + plain[:5]}


def _read(path, names, per_entry: bool, monkeypatch, **kw):
    with monkeypatch.context() as m:
        if per_entry:
            m.setattr(coco, "_entries_at_once", lambda entries, min_score: None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = read_coco_detections(path, names, **kw)
    return out, [str(w.message) for w in caught]


def _same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for f in a:
        for x, y in zip(a[f], b[f]):
            for name in ("poses", "face", "source_index"):
                u, v = getattr(x, name), getattr(y, name)
                assert u.dtype == v.dtype and u.shape == v.shape and np.array_equal(u, v), (f, name)


@pytest.mark.parametrize("min_score", [0.0, 0.3])
def test_the_whole_file_reading_gives_what_entry_by_entry_gives(tmp_path, monkeypatch, min_score):
    rng = np.random.default_rng(0)
    for name, entries in _files(rng).items():
        (tmp_path / f"{name}.json").write_text(json.dumps(entries))
    for names in (["a"], ["b"], ["a", "b", "c"]):
        fast, fast_warnings = _read(tmp_path, names, False, monkeypatch, min_score=min_score)
        slow, slow_warnings = _read(tmp_path, names, True, monkeypatch, min_score=min_score)
        _same(fast, slow)
        assert fast_warnings == slow_warnings
    assert any("no 'score'" in w for w in fast_warnings) and any("(0, 0)" in w for w in fast_warnings)
    assert any("negative" in w for w in fast_warnings) and any("category_id" in w for w in fast_warnings)
    # the file really took the whole-file path
    entries = json.loads((tmp_path / "b.json").read_text())
    assert coco._entries_at_once(entries, 0.0) is not None


def test_entries_the_whole_file_path_leaves_to_the_entry_by_entry_reading(tmp_path, monkeypatch):
    kps = [10.0, 20.0, 0.9] * 17
    for entry in ({"image_id": 3.0, "keypoints": kps, "score": 0.5},  # a float frame index: accepted
                  {"image_id": 3, "keypoints": [kps[i:i + 3] for i in range(0, 51, 3)], "score": 0.5},  # nested
                  {"image_id": 3, "keypoints": kps, "score": 2 ** 60}):  # an integer score beyond float64's
        (tmp_path / "0.json").write_text(json.dumps([entry]))
        assert coco._entries_at_once([entry], 0.0) is None
        fast, fast_warnings = _read(tmp_path, ["0"], False, monkeypatch)
        slow, slow_warnings = _read(tmp_path, ["0"], True, monkeypatch)
        _same(fast, slow)
        assert list(fast) == [3] and fast_warnings == slow_warnings
    for entry in ({"image_id": 0, "keypoints": kps, "score": True}, {"image_id": -1, "keypoints": kps},
                  {"image_id": 0, "keypoints": kps[:-1] + ["x"]}, {"image_id": 0, "keypoints": kps, "score": None}):
        assert coco._entries_at_once([entry], 0.0) is None
        (tmp_path / "0.json").write_text(json.dumps([_entry(np.random.default_rng(1), 0), entry]))
        with pytest.raises(DisposeInputError) as info:
            read_coco_detections(tmp_path, ["0"])
        assert info.value.field.startswith("[1]")


def test_an_index_range_keeps_its_frames_and_checks_every_entry(tmp_path, monkeypatch):
    rng = np.random.default_rng(2)
    for name, entries in _files(rng).items():
        (tmp_path / f"{name}.json").write_text(json.dumps(entries))
    every, every_warnings = _read(tmp_path, ["a", "b"], False, monkeypatch)
    some, some_warnings = _read(tmp_path, ["a", "b"], False, monkeypatch, index_range=range(5, 30, 2))
    _same(some, {f: v for f, v in every.items() if f in range(5, 30, 2)})
    assert some_warnings == every_warnings  # the files' warnings count all their entries
    bad = json.loads((tmp_path / "a.json").read_text()) + [{"image_id": 500, "keypoints": [1.0] * 50}]
    (tmp_path / "a.json").write_text(json.dumps(bad))
    with pytest.raises(DisposeInputError, match="51 numbers"):  # an entry outside the range is still checked
        read_coco_detections(tmp_path, ["a"], index_range=range(0, 5))


def test_rounding_is_pythons_round():
    rng = np.random.default_rng(3)
    for digits in (2, 5):
        halves = (rng.integers(-10 ** 7, 10 ** 7, 2000) + 0.5) / 10 ** digits
        x = np.concatenate([rng.normal(0, 3000, 20000), rng.normal(0, 1e-3, 2000), rng.normal(0, 1e12, 2000),
                            halves, np.nextafter(halves, np.inf), np.nextafter(halves, -np.inf),
                            [0.0, -0.0, -1e-9, 2.675, 0.125, 1e300, np.inf, -np.inf, np.nan]])
        ours = _rounded(x, digits)
        theirs = np.array([round(float(v), digits) for v in x])
        assert ours.tobytes() == theirs.tobytes()  # every bit, the sign of zero and NaN included


def _entry_before(p: FramePrediction) -> dict:
    """frame_entry as it was before it was vectorised (the reference of the file's bytes)."""
    def joint_list(poses, valid):
        return [[round(float(c), 2) for c in poses[j]] if valid[j] else None for j in range(len(poses))]
    valid = p.triangulated()
    people = []
    for i in range(p.poses.shape[0]):
        person = {"id": i, "score": round(float(p.scores[i]), 5), "joints": joint_list(p.poses[i], valid[i])}
        if p.face is not None:
            person["face"] = joint_list(p.face[i], p.face_valid[i])
        if p.completed is not None and (p.completed[i] & ~valid[i]).any():
            person["completed"] = joint_list(p.poses[i], p.completed[i] & ~valid[i])
        if p.detections is not None:
            person["detections"] = [int(n) if n >= 0 else None for n in p.detections[i]]
        if p.track is not None:
            person["track"] = int(p.track[i])
        people.append(person)
    return {"frame": int(p.frame), "people": people}


def _predictions(rng, n=60):
    out = []
    for f in range(n):
        P = int(rng.integers(0, 4))
        valid = rng.random((P, 15)) < 0.8
        completed = ~valid & (rng.random((P, 15)) < 0.5)
        extra = {}
        if f % 2:
            extra = dict(face=rng.normal(0, 800, (P, 5, 3)), face_valid=rng.random((P, 5)) < 0.7)
        if f % 3:
            extra["detections"] = rng.integers(-1, 9, (P, 4))
            extra["track"] = rng.integers(0, 20, P)
        poses = rng.normal(0, 1500, (P, 15, 3)).round(rng.integers(2, 6))  # values at a half too
        out.append(FramePrediction(f, poses.astype(np.float32) if f % 5 == 0 else poses, rng.uniform(0, 1, P),
                                   valid if f % 7 else None, completed=completed if f % 4 else None, **extra))
    return out


def test_frame_entries_and_their_reading_back_are_as_before():
    preds = _predictions(np.random.default_rng(4))
    assert json.dumps([frame_entry(p) for p in preds]) == json.dumps([_entry_before(p) for p in preds])
    back = as_written(preds)
    slow = frames_from_entries(json.loads(json.dumps([_entry_before(p) for p in preds])), "x")
    for a, b in zip(back, slow):
        for name in ("poses", "scores", "valid", "face", "face_valid", "completed", "detections", "track"):
            u, v = getattr(a, name), getattr(b, name)
            assert (u is None and v is None) or (u.dtype == v.dtype and np.array_equal(u, v)), name


@pytest.mark.parametrize("joint, match", [([1.0, True, 2.0], "joint 3 is"), ([1.0, float("nan"), 2.0], "joint 3 is"),
                                          ([1.0, 2.0], "joint 3 is"), (["1", 2.0, 3.0], "joint 3 is"),
                                          ([10 ** 400, 2.0, 3.0], "joint 3 is")])
def test_a_bad_joint_in_a_predictions_file_is_still_named(joint, match):
    entry = _entry_before(_predictions(np.random.default_rng(5), 2)[1])
    entry["people"] = entry["people"][:1] or [{"id": 0, "score": 0.5, "joints": [None] * 15}]
    entry["people"][0]["joints"][3] = joint
    with pytest.raises(DisposeInputError, match=match) as info:
        frames_from_entries([entry], "x.json")
    assert info.value.field == "frames[0].people[0].joints[3]"


def test_distances_to_two_sets_of_poses_at_once_are_those_of_each():
    rng = np.random.default_rng(6)
    for _ in range(200):
        A, B = rng.integers(1, 6, 2)
        a, b, c = rng.normal(0, 1000, (A, 15, 3)), rng.normal(0, 1000, (B, 15, 3)), rng.normal(0, 1000, (B, 15, 3))
        a[rng.random((A, 15)) < 0.1] = np.nan
        av, bv = rng.random((A, 15)) < 0.7, rng.random((B, 15)) < 0.7
        both = pose_distances(a, av, np.concatenate([b, c]), np.concatenate([bv, bv]), 3)
        assert np.array_equal(both[:, :B], pose_distances(a, av, b, bv, 3), equal_nan=True)
        assert np.array_equal(both[:, B:], pose_distances(a, av, c, bv, 3), equal_nan=True)


def test_predict_says_what_it_does_before_and_after_predicting(tmp_path, capsys):
    write_coco_folder(tmp_path, generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=7), 3))
    assert predict_on_coco_folder(tmp_path, "mvpose") == 0
    err = capsys.readouterr().err
    assert f"reading the detections of 3 cameras from {tmp_path / 'dets'} ..." in err
    assert f"tracking the people of 3 frames and writing {tmp_path / 'poses.json'} ..." in err
    preds = read_predictions(tmp_path / "poses.json")
    write_predictions(tmp_path / "again.json", preds, "mvpose")
    assert [p.track.tolist() for p in read_predictions(tmp_path / "again.json")] == [p.track.tolist() for p in preds]


def test_a_refused_resume_comes_before_the_detections_are_read(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(resumable, "PART_SECONDS", 0.0)
    write_coco_folder(tmp_path, generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=8), 3))
    real_run_spec = predict_cli.run_spec
    monkeypatch.setattr(predict_cli, "run_spec", run_spec_interrupted_after(real_run_spec, 1))
    assert predict_on_coco_folder(tmp_path, "mvpose") == 130
    monkeypatch.setattr(predict_cli, "run_spec", real_run_spec)
    read = []
    real_load = predict_cli.load_user_frames
    monkeypatch.setattr(predict_cli, "load_user_frames", lambda *a, **k: read.append(1) or real_load(*a, **k))
    capsys.readouterr()
    assert predict_on_coco_folder(tmp_path, "mvpose", ("--min-score", "0.1")) == 2
    err = capsys.readouterr().err
    assert "min_score 0.0 there, 0.1 now" in err and "reading the detections" not in err and not read
    assert predict_on_coco_folder(tmp_path, "mvpose") == 0 and read  # the same settings: resumed
    assert "resuming: 1 of 3 frames" in capsys.readouterr().out
