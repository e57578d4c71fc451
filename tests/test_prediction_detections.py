"""Each predicted person names the 2D detections it was triangulated from, in the detection files' numbering."""
from __future__ import annotations

import json

import numpy as np
import pytest

from coco_helpers import p15_to_coco, predict_on_coco_folder
from dispose.data.calibration import write_native_calibration
from dispose.data.coco import read_coco_detections
from dispose.data.frames import ViewDetections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.data.user_detections import load_user_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.methods import detection_numbers
from dispose.pipeline.output import FramePrediction, read_predictions, write_predictions
from dispose.pipeline.run import unused_cameras

JUNK_SCORE = 0.01  # below the --min-score of the tests, so that the reader drops these entries


def _entry(frame: int, coco: np.ndarray, score: float) -> dict:
    return {"image_id": frame, "category_id": 1, "keypoints": [float(x) for x in coco.ravel()], "score": score}


def _write_rig(tmp_path, frames) -> dict[tuple[str, int], int]:
    """Calibration and COCO files with a low-score junk entry before every real one (so the file numbering
    differs from the rows kept at --min-score 0.05); returns {(camera, entry number): true person id}."""
    cams = frames[0].cameras
    write_native_calibration(cams, tmp_path / "calib.json")
    (tmp_path / "dets").mkdir()
    owner = {}
    for v, name in enumerate(cams.names):
        entries = []
        for f in frames:
            view = f.views[v]
            for row in range(view.num_detections):
                coco = p15_to_coco(view.poses[row])
                entries.append(_entry(f.index, coco * np.array([1.0, 1.0, JUNK_SCORE]), JUNK_SCORE))
                owner[(name, len(entries))] = int(view.person_ids[row])
                entries.append(_entry(f.index, coco, float(coco[coco[:, 2] > 0, 2].mean())))
        (tmp_path / "dets" / f"{name}.json").write_text(json.dumps(entries))
    return owner


def test_coco_reader_numbers_detections_by_their_place_in_the_file(tmp_path):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=1), 2)
    _write_rig(tmp_path, frames)
    names = list(frames[0].cameras.names)
    every = read_coco_detections(tmp_path / "dets", names)
    high = read_coco_detections(tmp_path / "dets", names, min_score=0.05)
    for f in frames:
        for v in range(3):
            n = f.views[v].num_detections
            start = sum(2 * g.views[v].num_detections for g in frames if g.index < f.index)  # entries before
            assert every[f.index][v].source_index.tolist() == list(range(start, start + 2 * n))
            assert high[f.index][v].source_index.tolist() == list(range(start + 1, start + 2 * n, 2))


def test_min_score_keeps_each_detections_number(tmp_path):
    frames = generate_frames(SceneConfig(num_people=(3, 3), num_views=3, seed=2), 1)
    _write_rig(tmp_path, frames)
    cams = frames[0].cameras
    loaded = load_user_frames(tmp_path / "dets", cams, min_score=0.05)
    for view, truth in zip(loaded[0].views, frames[0].views):
        assert view.num_detections == truth.num_detections
        assert view.detection_numbers.tolist() == list(range(1, 2 * truth.num_detections, 2))


@pytest.mark.parametrize("method", ["mvpose", "dispose-stage1"])
def test_predicted_people_name_the_file_entries_of_one_true_person(tmp_path, method):
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=4, seed=4), 3)
    owner = _write_rig(tmp_path, frames)
    assert predict_on_coco_folder(tmp_path, method, ("--min-score", "0.05")) == 0
    doc = json.loads((tmp_path / "poses.json").read_text())
    names = list(frames[0].cameras.names)
    assert doc["cameras"] == names
    people = [p for fr in doc["frames"] for p in fr["people"]]
    assert people
    for person in people:
        used = [(names[v], n) for v, n in enumerate(person["detections"]) if n is not None]
        assert len(used) >= 2
        assert len({owner[u] for u in used}) == 1  # one true person behind all of them
    read = read_predictions(tmp_path / "poses.json")
    assert [p.detections.tolist() for p in read if p.poses.shape[0]] == \
        [[[-1 if n is None else n for n in person["detections"]] for person in fr["people"]]
         for fr in doc["frames"] if fr["people"]]


def test_detection_numbers_map_rows_and_keep_dustbins():
    views = (ViewDetections(poses=np.zeros((2, 15, 3)), source_index=np.array([7, 9])),
             ViewDetections(poses=np.zeros((1, 15, 3))))
    edges = np.array([[1, -1], [0, 0], [-1, 0]])
    assert detection_numbers(edges, views).tolist() == [[9, -1], [7, 0], [-1, 0]]


def test_source_index_must_number_every_detection():
    with pytest.raises(DisposeInputError, match="source_index"):
        ViewDetections(poses=np.zeros((2, 15, 3)), source_index=np.array([1]))
    with pytest.raises(DisposeInputError, match="source_index"):
        ViewDetections(poses=np.zeros((2, 15, 3)), source_index=np.array([0.5, 1.0]))


def _one_person(detections) -> FramePrediction:
    return FramePrediction(0, np.ones((1, 15, 3)), np.ones(1), np.ones((1, 15), bool),
                           detections=None if detections is None else np.array([detections]))


@pytest.mark.parametrize("bad, field", [([1, "x"], "people[0].detections"), ([1, -2], "people[0].detections"),
                                        ([True, 1], "people[0].detections"), ("0 1", "people[0].detections")])
def test_malformed_detections_are_named(tmp_path, bad, field):
    path = tmp_path / "p.json"
    write_predictions(path, [_one_person([0, 1])], "mvpose", ["a", "b"])
    doc = json.loads(path.read_text())
    doc["frames"][0]["people"][0]["detections"] = bad
    path.write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError) as e:
        read_predictions(path)
    assert field in e.value.field and str(e.value.file) == str(path)


def test_detections_must_match_the_camera_count(tmp_path):
    path = tmp_path / "p.json"
    with pytest.raises(DisposeInputError, match="detections name 3 cameras, cameras lists 2"):  # the writer refuses
        write_predictions(path, [_one_person([0, 1, -1])], "mvpose", ["a", "b"])
    write_predictions(path, [_one_person([0, 1, -1])], "mvpose", ["a", "b", "c"])
    doc = json.loads(path.read_text())
    doc["cameras"] = ["a", "b"]  # a file edited by hand: the reader refuses it
    path.write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="3 entries per person for 2 cameras"):
        read_predictions(path)
    write_predictions(path, [_one_person([0, -1])], "mvpose", ["a", "b"])
    assert read_predictions(path)[0].detections.tolist() == [[0, -1]]
    write_predictions(path, [_one_person(None)], "mvpose")
    assert read_predictions(path)[0].detections is None and "cameras" not in json.loads(path.read_text())


def test_unused_cameras_counts_predictions_read_back_from_a_file():
    """A resumed predict checks its saved frames too: they have ``detections`` and no ``edges``."""
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=5), 6)
    preds = []
    for f in frames:
        rows = [np.arange(v.num_detections) for v in f.views]
        P = min(len(r) for r in rows)
        edges = np.stack([r[:P] for r in rows], 1)
        edges[:, 3] = -1  # camera 3 never used
        preds.append(FramePrediction(f.index, np.ones((P, 15, 3)), np.ones(P), detections=edges))
    assert [bad[0] for bad in unused_cameras(frames, preds)] == [frames[0].cameras.names[3]]
    assert unused_cameras(frames, [FramePrediction(p.frame, p.poses, p.scores) for p in preds]) == []


def test_detections_of_some_people_only_are_refused(tmp_path):
    path = tmp_path / "p.json"
    two = FramePrediction(0, np.ones((2, 15, 3)), np.ones(2), np.ones((2, 15), bool), detections=np.array([[0, 1]] * 2))
    write_predictions(path, [two], "mvpose", ["a", "b"])
    doc = json.loads(path.read_text())
    del doc["frames"][0]["people"][1]["detections"]
    path.write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="every person of a frame has detections"):
        read_predictions(path)


def test_a_frame_without_people_reads_back_with_an_empty_detections_array(tmp_path):
    path = tmp_path / "p.json"
    write_predictions(path, [_one_person([0, 1]), FramePrediction.empty(1)], "mvpose", ["a", "b"])
    back = read_predictions(path)
    assert back[0].detections.tolist() == [[0, 1]] and back[1].detections.shape == (0, 2)
    write_predictions(path, [_one_person(None), FramePrediction.empty(1)], "mvpose", ["a", "b"])
    assert all(p.detections is None for p in read_predictions(path))


def test_most_cameras_unused_are_all_named():
    """Three of five cameras unused (their centres given as t, a fresh-user audit): the median camera is one of
    them, so the median rule named none; the second best-used camera is the reference."""
    from dispose.data.user_detections import poorly_used_cameras
    names = ["a", "b", "c", "d", "e"]
    frames = np.full(5, 12)
    bad = poorly_used_cameras(names, np.array([25, 23, 0, 0, 1]), np.full(5, 27), frames, people=np.full(5, 19))
    assert [b[0] for b in bad] == ["c", "d", "e"]
    assert poorly_used_cameras(names, np.array([25, 23, 22, 21, 24]), np.full(5, 27), frames) == []
    # only two cameras counted (the others below the frame minimum): the weaker one is compared with their mean
    bad = poorly_used_cameras(names, np.array([25, 0, 3, 0, 0]), np.full(5, 27), np.array([12, 12, 2, 1, 0]))
    assert [b[0] for b in bad] == ["b"]
