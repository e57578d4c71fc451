"""COCO keypoint result files: round trip, score filter, and malformed input."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from dispose.data.coco import read_coco_detections, write_coco_detections
from dispose.data.skeletons import to_panoptic15
from dispose.errors import DisposeInputError

CAMS = ("00_03", "00_06")


def _poses(rng, n):
    p = np.zeros((n, 17, 3))
    p[..., 0] = rng.uniform(0, 1920, (n, 17))
    p[..., 1] = rng.uniform(0, 1080, (n, 17))
    p[..., 2] = rng.uniform(0.2, 1.0, (n, 17))
    return p


def test_round_trip(tmp_path, rng):
    data = {4: [_poses(rng, 2), _poses(rng, 0)], 7: [_poses(rng, 1), _poses(rng, 3)]}
    write_coco_detections(tmp_path, CAMS, data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00_03.json", "00_06.json"]
    dets = read_coco_detections(tmp_path, CAMS)
    assert sorted(dets) == [4, 7]
    assert [v.num_detections for v in dets[4]] == [2, 0] and [v.num_detections for v in dets[7]] == [1, 3]
    np.testing.assert_allclose(dets[7][1].poses, to_panoptic15(data[7][1], "coco17"))
    assert dets[7][1].source_joint_set == "coco17"


def test_min_score_and_categories(tmp_path):
    kps = [10.0, 20.0, 0.9] * 17
    entries = [{"image_id": 0, "category_id": 1, "keypoints": kps, "score": 0.95},
               {"image_id": 0, "category_id": 1, "keypoints": kps, "score": 0.2},
               {"image_id": 1, "category_id": 2, "keypoints": kps, "score": 0.99}]
    (tmp_path / "0.json").write_text(json.dumps(entries))
    assert read_coco_detections(tmp_path, ["0"])[0][0].num_detections == 2
    dets = read_coco_detections(tmp_path, ["0"], min_score=0.5)
    assert list(dets) == [0] and dets[0][0].num_detections == 1  # category 2 skipped, low score dropped


@pytest.mark.parametrize("entry, match", [
    ({"image_id": 0, "keypoints": [1.0] * 50, "score": 1.0}, "51 numbers"),
    ({"image_id": 0.5, "keypoints": [1.0] * 51, "score": 1.0}, "image_id"),
    ({"image_id": "3", "keypoints": [1.0] * 51, "score": 1.0}, "image_id"),
    ({"image_id": 0, "keypoints": [1.0] * 51, "score": float("nan")}, "score is NaN"),
    ({"keypoints": [1.0] * 51}, r"entry without image_id \(it has \['keypoints'\]\)"),
    ({"image_id": 0, "keypoint": [1.0] * 51, "score": 1.0}, r"without keypoints \(it has \['image_id', 'keypoint', 'score'\]\)"),
    ("a string", "entry is a str, not an object"),
    ({"image_id": 0, "keypoints": [1.0] * 50 + ["12.5"], "score": 1.0}, "keypoint value 50 is '12.5', not a number"),
    ({"image_id": 0, "keypoints": [1.0] * 50 + [True], "score": 1.0}, "keypoint value 50 is True"),
    ({"image_id": 0, "keypoints": [1.0] * 50 + [10 ** 400], "score": 1.0}, "keypoints are not numbers"),  # overflow
])
def test_malformed_entries(tmp_path, entry, match):
    (tmp_path / "0.json").write_text(json.dumps([entry]))
    with pytest.raises(DisposeInputError, match=match) as info:
        read_coco_detections(tmp_path, ["0"])
    assert "0.json" in str(info.value)


def test_entries_without_score_or_with_unknown_keys_warn(tmp_path):
    """A typo of "score" went unnoticed: the mean keypoint score (which --min-score filters) silently replaced it."""
    good = {"image_id": 0, "keypoints": [10.0, 10.0, 0.9] * 17, "score": 0.8}
    typo = {**{k: v for k, v in good.items() if k != "score"}, "scroe": 0.8}
    (tmp_path / "0.json").write_text(json.dumps([good, typo]))
    with pytest.warns(UserWarning, match=r"1 of 2 entries have no 'score' \(it has other keys: 'scroe'\)"):
        read_coco_detections(tmp_path, ["0"])
    (tmp_path / "0.json").write_text(json.dumps([{**good, "bboxx": [0, 0, 1, 1]}]))
    with pytest.warns(UserWarning, match=r"keys that COCO results do not have were ignored: 'bboxx' \(1 entries\)"):
        read_coco_detections(tmp_path, ["0"])
    (tmp_path / "0.json").write_text(json.dumps([{**good, "bbox": [0, 0, 1, 1], "category_id": 1}]))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_coco_detections(tmp_path, ["0"])  # a standard result: silent


def test_missing_camera_file(tmp_path):
    (tmp_path / "0.json").write_text("[]")
    with pytest.raises(DisposeInputError, match="camera '1'.*'0'"):
        read_coco_detections(tmp_path, ["0", "1"])
    with pytest.raises(DisposeInputError, match="not found"):
        read_coco_detections(tmp_path / "missing", ["0"])


def test_all_entries_of_another_category_warn(tmp_path):
    kps = [10.0, 20.0, 0.9] * 17
    (tmp_path / "0.json").write_text(json.dumps([{"image_id": 0, "category_id": 2, "keypoints": kps}] * 3))
    with pytest.warns(UserWarning, match="all 3 entries have a category_id other than 1"):
        assert read_coco_detections(tmp_path, ["0"]) == {}


def _user_folder(tmp_path, transform):
    """Two ring cameras (1000 x 800) and one COCO file each, keypoints passed through ``transform``."""
    from ring_rigs import ring_cams
    cams = ring_cams(2)
    rng = np.random.default_rng(0)
    poses = _poses(rng, 2)
    poses[..., 0] *= 1000 / 1920
    poses[..., 1] *= 800 / 1080
    write_coco_detections(tmp_path, cams.names, {0: [transform(poses.copy()), transform(poses.copy())]})
    return cams


@pytest.mark.parametrize("transform, match", [
    (lambda p: p / np.array([1000.0, 800.0, 1.0]), "normalised coordinates"),
    (lambda p: p * np.array([1.0, 1.0, 100.0]), "scores reach"),
    (lambda p: p + np.array([3000.0, 0.0, 0.0]), "far outside"),
])
def test_user_detections_in_another_convention_warn(tmp_path, transform, match):
    from dispose.data.user_detections import load_user_frames
    cams = _user_folder(tmp_path, transform)
    with pytest.warns(UserWarning, match=match):
        load_user_frames(tmp_path, cams)


def test_user_detections_in_pixels_do_not_warn(tmp_path):
    import warnings

    from dispose.data.user_detections import load_user_frames
    cams = _user_folder(tmp_path, lambda p: p)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(load_user_frames(tmp_path, cams)) == 1


def test_missing_user_file_is_named(tmp_path):
    from dispose.data.user_detections import load_user_frames
    cams = _user_folder(tmp_path, lambda p: p)
    (tmp_path / f"{cams.names[1]}.json").unlink()
    with pytest.raises(DisposeInputError, match=rf"missing detection file\(s\) \['{cams.names[1]}.json'\]") as e:
        load_user_frames(tmp_path, cams)
    assert e.value.field == "--detections" and "--cameras" not in str(e.value)  # most cameras have files


def test_files_for_a_few_of_many_cameras_suggest_cameras(tmp_path):
    """A calibration of many cameras (a Panoptic dome) with files for a few: --cameras names those."""
    from dispose.data.user_detections import load_user_frames
    from dispose.geometry import Cameras
    cams = _user_folder(tmp_path, lambda p: p)
    extra = Cameras.create(cams.K.repeat(3, 1, 1), cams.R.repeat(3, 1, 1), cams.t.repeat(3, 1), cams.dist.repeat(3, 1),
                           image_size=cams.image_size.repeat(3, 1),
                           names=[*cams.names, *(f"{x}{i}" for x in "xy" for i in cams.names)])
    with pytest.raises(DisposeInputError, match=rf"pass --cameras {','.join(cams.names)} \(fix: "):
        load_user_frames(tmp_path, extra)


def test_index_named_files_beyond_the_calibration_warn(tmp_path, data_root):
    """Shelf's five BODY25 files with a four-camera calibration: the fifth is named as unused."""
    import shutil
    import warnings

    from dispose.data.calibration import load_calibration, write_native_calibration
    from dispose.data.user_detections import load_user_frames
    body25 = data_root / "shelf" / "openpose_body25"
    for v in range(5):
        shutil.copy(body25 / f"{v}.txt", tmp_path / f"{v}.txt")
    cams = load_calibration(body25 / "calibration_4da.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_user_frames(tmp_path, cams, frames=[0])[0].num_views == 5  # all five: no warning
    four = cams.subset([0, 1, 2, 3])
    write_native_calibration(four, tmp_path / "calib4.json")
    with pytest.warns(UserWarning, match=r"\['4.txt'\] have no camera in the calibration"):
        load_user_frames(tmp_path, load_calibration(tmp_path / "calib4.json"), frames=[0])
    with warnings.catch_warnings():  # an explicit subset (predict --cameras) is no mistake
        warnings.simplefilter("error")
        load_user_frames(tmp_path, four, frames=[0], view_ids=[0, 1, 2, 3])
    skip1 = cams.subset([0, 2, 3, 4])  # cameras named 0, 2, 3, 4: file 1.txt is the unused one
    write_native_calibration(skip1, tmp_path / "calib4b.json")
    with pytest.warns(UserWarning, match=r"\['1.txt'\] have no camera in the calibration"):
        load_user_frames(tmp_path, load_calibration(tmp_path / "calib4b.json"), frames=[0])


def test_index_range_groups_only_the_frames_asked_for(data_root):
    from dispose.data.calibration import load_calibration
    from dispose.data.user_detections import load_user_frames
    body25 = data_root / "shelf" / "openpose_body25"
    cams = load_calibration(body25 / "calibration_4da.json")
    some = load_user_frames(body25, cams, index_range=range(10, 13))
    assert [f.index for f in some] == [10, 11, 12]
    full = load_user_frames(body25, cams, frames=[11])[0]
    assert all(np.array_equal(a.poses, b.poses) for a, b in zip(some[1].views, full.views))


def test_nan_and_null_keypoints_are_missing_joints(tmp_path):
    kps = [10.0, 20.0, 0.9] * 17
    kps[3:6] = [float("nan"), 5.0, 0.8]  # joint 1 NaN
    kps[6] = None  # joint 2 null (JSON null)
    text = json.dumps([{"image_id": 0, "keypoints": kps, "score": 0.9}])
    (tmp_path / "0.json").write_text(text.replace("NaN", "null"))
    view = read_coco_detections(tmp_path, ["0"])[0][0]
    assert view.num_detections == 1 and np.isfinite(view.poses).all()


def test_files_in_other_case_are_pointed_out(tmp_path):
    from dispose.data.user_detections import load_user_frames
    (tmp_path / "probe").touch()
    if (tmp_path / "PROBE").exists():
        pytest.skip("case-insensitive file system: other case finds the files")
    cams = _user_folder(tmp_path, lambda p: p)
    for name in cams.names:
        (tmp_path / f"{name}.json").rename(tmp_path / f"{name}.JSON")
    with pytest.raises(DisposeInputError, match=r"in other upper/lower case: rename them"):
        load_user_frames(tmp_path, cams)



def test_scores_and_keypoints_that_mean_something_else_warn(tmp_path):
    """A fresh-user audit: negative (logit) and percent detection scores, keypoints at (0, 0) with a score
    (a detector's "missing") and some entries of another category went through without a word."""
    kps = [10.0, 20.0, 0.9] * 17
    origin = [0.0, 0.0, 0.5] * 2 + [10.0, 20.0, 0.9] * 15  # two joints "missing" at (0, 0)
    entries = [{"image_id": 0, "keypoints": kps, "score": -0.1}, {"image_id": 0, "keypoints": kps, "score": 90},
               {"image_id": 0, "keypoints": origin, "score": 0.9}, {"image_id": 0, "category_id": 2, "keypoints": kps}]
    (tmp_path / "0.json").write_text(json.dumps(entries))
    with pytest.warns(UserWarning) as caught:
        dets = read_coco_detections(tmp_path, ["0"])
    said = " ".join(str(w.message) for w in caught)
    assert "1 of 4 entries have a negative detection score" in said and "dropped" in said
    assert "above 1 (percent, or" in said and "2 keypoints lie exactly at pixel (0, 0)" in said
    assert "1 of 4 entries have a category_id other than 1" in said
    view = dets[0][0]
    assert view.num_detections == 2  # the negative one is dropped, as --min-score 0 says
    coco_nose_and_eye = view.face[1, :2, 2]
    assert (coco_nose_and_eye == 0).all()  # the (0, 0) keypoints are missing joints


def test_nested_keypoint_lists_of_text_are_refused(tmp_path):
    (tmp_path / "0.json").write_text(json.dumps([{"image_id": 0, "keypoints": [["1", "2", "0.9"]] * 17,
                                                  "score": 1.0}]))
    with pytest.raises(DisposeInputError, match="keypoint value 0 is '1', not a number"):
        read_coco_detections(tmp_path, ["0"])


def test_keypoints_in_another_joint_order_warn(tmp_path):
    """The first five COCO-17 keypoints are the head's: another order (e.g. Human3.6M's) spreads them over the body."""
    person = np.array([[100, 50], [95, 45], [105, 45], [90, 50], [110, 50], [80, 80], [120, 80], [70, 120],
                       [130, 120], [65, 160], [135, 160], [90, 160], [110, 160], [90, 220], [110, 220], [90, 280],
                       [110, 280]], dtype=float)
    def entries(xy):
        return [{"image_id": i, "keypoints": np.c_[xy + 7 * i, np.full(17, 0.9)].ravel().tolist(), "score": 0.9}
                for i in range(12)]
    (tmp_path / "0.json").write_text(json.dumps(entries(person)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_coco_detections(tmp_path, ["0"])
    (tmp_path / "0.json").write_text(json.dumps(entries(person[::-1])))  # ankles first
    with pytest.warns(UserWarning, match="do not look like COCO-17's order"):
        read_coco_detections(tmp_path, ["0"])
