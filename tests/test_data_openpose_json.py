"""OpenPose --write_json folders (one per camera, one file per frame) as a detection layout."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dispose.cli.main import main
from dispose.data.body25 import read_body25
from dispose.data.openpose_json import (COCO18_TO_COCO17, frame_number, read_openpose_folders,
                                        write_openpose_folders)
from dispose.data.paf_grouping import group_body25
from dispose.data.skeletons import BODY25, COCO17, to_panoptic15
from dispose.data.user_detections import detect_layout, detection_file_stats, load_user_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.output import read_predictions

SHELF_SIZE = (1032, 776)
SHELF_FRAMES = range(300, 306)


@pytest.fixture(scope="module")
def shelf_openpose(data_root, tmp_path_factory):
    """Shelf's real BODY25 candidates of test frames 300-305, grouped into people as dispose does, written
    as OpenPose would have (``<camera index>/shelf_<frame:012d>_keypoints.json``): the same people in
    OpenPose's own JSON."""
    shelf = data_root / "shelf"
    root = tmp_path_factory.mktemp("openpose")
    seqs = [read_body25(shelf / "openpose_body25" / f"{v}.txt", SHELF_SIZE, first_frame=300) for v in range(5)]
    people = {f: [group_body25(s.frame(f).candidates, s.frame(f).pafs) for s in seqs] for f in SHELF_FRAMES}
    write_openpose_folders(root / "dets", [str(v) for v in range(5)], people, name="shelf")
    return shelf, root


def test_frame_numbers_come_from_the_names(tmp_path):
    from pathlib import Path
    assert frame_number(Path("video_000000000012_keypoints.json")) == 12
    assert frame_number(Path("cam1_frame0042_keypoints.json")) == 42
    assert frame_number(Path("000007.json")) == 7
    with pytest.raises(DisposeInputError, match="no frame number"):
        frame_number(Path("video_keypoints.json"))


def test_the_same_people_as_the_body25_reader(shelf_openpose):
    """Reading the JSON folders gives exactly the detections the BODY25 reader gives for those frames."""
    shelf, root = shelf_openpose
    from dispose.data.calibration import load_calibration
    cams = load_calibration(shelf / "calibration_shelf.json", image_size=SHELF_SIZE)
    assert detect_layout(root / "dets", cams) == "openpose"
    got = load_user_frames(root / "dets", cams)
    want = load_user_frames(shelf / "openpose_body25", cams, first_frame=300, index_range=SHELF_FRAMES)
    assert [f.index for f in got] == list(SHELF_FRAMES) == [f.index for f in want]
    for g, w in zip(got, want):
        assert g.meta["detections"] == "openpose"
        for gv, wv in zip(g.views, w.views):
            np.testing.assert_allclose(gv.poses, wv.poses, atol=1e-9)
            np.testing.assert_allclose(gv.face, wv.face, atol=1e-9)
            assert gv.source_joint_set == "body25"
            np.testing.assert_array_equal(gv.detection_numbers, np.arange(len(gv.poses)))


def test_predict_reads_openpose_folders_and_resumes(shelf_openpose, tmp_path, capsys):
    """``dispose predict`` on the folders = on the BODY25 files (same people, same poses); the resume settings
    sum each camera's folder up in one entry, and a changed file is named."""
    shelf, root = shelf_openpose
    dets = tmp_path / "dets"
    shutil.copytree(root / "dets", dets)
    calib = ["--calibration", str(shelf / "calibration_shelf.json"), "--image-size", "1032x776"]
    assert main(["predict", *calib, "--detections", str(dets), "--out", str(tmp_path / "a.json"),
                 "--method", "mvpose"]) == 0
    assert main(["predict", *calib, "--detections", str(shelf / "openpose_body25"), "--first-frame", "300",
                 "--frames", "300:306", "--out", str(tmp_path / "b.json"), "--method", "mvpose"]) == 0
    a, b = read_predictions(tmp_path / "a.json"), read_predictions(tmp_path / "b.json")
    assert [p.frame for p in a] == list(SHELF_FRAMES) == [p.frame for p in b]
    for pa, pb in zip(a, b):
        np.testing.assert_allclose(pa.poses, pb.poses, atol=1e-6)
    settings = json.loads((tmp_path / "a.json").read_text())["settings"]
    assert [s[0] for s in settings["detection_files"]] == [f"{v}/ ({len(SHELF_FRAMES)} files)" for v in range(5)]
    from dispose.data.calibration import load_calibration
    cams = load_calibration(shelf / "calibration_shelf.json", image_size=SHELF_SIZE)
    before = detection_file_stats(dets, cams)
    (dets / "2" / "shelf_000000000303_keypoints.json").write_text(json.dumps({"version": 1.3, "people": []}))
    assert detection_file_stats(dets, cams) != before


def test_coco18_people_are_read_in_coco17_order(tmp_path):
    """OpenPose's COCO model (18 joints, neck second, right before left) becomes COCO-17, then Panoptic-15."""
    rng = np.random.default_rng(0)
    coco17 = np.concatenate([rng.uniform(100, 900, (2, 17, 2)), rng.uniform(0.2, 1, (2, 17, 1))], -1)
    coco18 = np.zeros((2, 18, 3))
    coco18[:, list(COCO18_TO_COCO17)] = coco17
    coco18[:, 1] = (coco17[:, 5] + coco17[:, 6]) / 2  # the neck, which COCO-17 lacks
    write_openpose_folders(tmp_path, ["a", "b"], {4: [coco18, coco18[:1]]})
    frames = read_openpose_folders([tmp_path / "a", tmp_path / "b"])
    assert list(frames) == [4]
    np.testing.assert_allclose(frames[4][0].poses, to_panoptic15(coco17, COCO17.name))
    assert frames[4][1].poses.shape == (1, 15, 3) and frames[4][0].source_joint_set == "coco17"


def _folder(tmp_path, people_of_frame: dict[str, object]):
    for cam in ("0", "1"):
        (tmp_path / cam).mkdir(parents=True, exist_ok=True)
        for name, doc in people_of_frame.items():
            (tmp_path / cam / name).write_text(json.dumps(doc))
    return [tmp_path / "0", tmp_path / "1"]


BODY25_PERSON = {"pose_keypoints_2d": [100.0, 200.0, 0.9] * BODY25.num_joints}


@pytest.mark.parametrize("doc, field, match", [
    ([BODY25_PERSON], "people", "'people' list"),
    ({"people": [{"face_keypoints_2d": []}]}, "people[0]", "without pose_keypoints_2d"),
    ({"people": [{"pose_keypoints_2d": [1.0] * 45}]}, "people[0].pose_keypoints_2d", "neither BODY_25"),
    ({"people": [{"pose_keypoints_2d": ["1"] * 75}]}, "people[0].pose_keypoints_2d", "not a number"),
    ({"people": [BODY25_PERSON, {"pose_keypoints_2d": [1.0] * 54}]}, "people", "two keypoint models \\(body25, coco18\\)"),
    ({"people": ["x"]}, "people[0]", "not an object"),
])
def test_malformed_files_name_the_file_and_field(tmp_path, doc, field, match):
    folders = _folder(tmp_path, {"v_000000000000_keypoints.json": doc})
    with pytest.raises(DisposeInputError, match=match) as e:
        read_openpose_folders(folders)
    assert e.value.field == field and "v_000000000000_keypoints.json" in str(e.value)


def test_two_files_of_one_frame_and_old_keys(tmp_path):
    folders = _folder(tmp_path, {"a_000000000001_keypoints.json": {"people": [BODY25_PERSON]},
                                 "b_000000000001_keypoints.json": {"people": []}})
    with pytest.raises(DisposeInputError, match="gives frame 1"):
        read_openpose_folders(folders)
    old = {"people": [{"pose_keypoints": BODY25_PERSON["pose_keypoints_2d"]}]}  # OpenPose 1.0-1.1
    folders = _folder(tmp_path / "old", {"x_000000000003_keypoints.json": old})
    frames = read_openpose_folders(folders, index_range=range(3, 4))
    assert frames[3][0].poses.shape == (1, 15, 3)
    assert read_openpose_folders(folders, index_range=range(0, 3)) == {}


def test_missing_and_extra_camera_folders(tmp_path):
    from dispose.geometry import Cameras
    cams = Cameras.create(K=np.tile(np.array([[1000.0, 0, 500], [0, 1000, 400], [0, 0, 1]]), (3, 1, 1)),
                          R=np.tile(np.eye(3), (3, 1, 1)), t=np.array([[0.0, 0, 4000], [500, 0, 4000], [0, 500, 4000]]),
                          image_size=np.tile([1000, 800], (3, 1)))
    _folder(tmp_path, {"v_000000000000_keypoints.json": {"people": [BODY25_PERSON]}})
    with pytest.raises(DisposeInputError, match=r"missing OpenPose / EasyMocap JSON folder\(s\) \['2/'\]"):
        load_user_frames(tmp_path, cams)
    (tmp_path / "2").mkdir()
    (tmp_path / "2" / "v_000000000000_keypoints.json").write_text(json.dumps({"people": []}))
    (tmp_path / "9").mkdir()
    (tmp_path / "9" / "v_000000000000_keypoints.json").write_text(json.dumps({"people": []}))
    with pytest.warns(UserWarning, match=r"OpenPose / EasyMocap folder\(s\) \['9'\] have no camera"):
        frames = load_user_frames(tmp_path, cams)
    assert [len(v.poses) for v in frames[0].views] == [1, 1, 0]
    (tmp_path / "0.json").write_text("[]")
    (tmp_path / "1.json").write_text("[]")
    (tmp_path / "2.json").write_text("[]")
    with pytest.raises(DisposeInputError, match="which detector's"):
        load_user_frames(tmp_path, cams)


def test_a_renamed_frame_file_changes_the_fingerprint_and_other_json_is_ignored(shelf_openpose, tmp_path):
    shelf, root = shelf_openpose
    from dispose.data.calibration import load_calibration
    cams = load_calibration(shelf / "calibration_shelf.json", image_size=SHELF_SIZE)
    dets = tmp_path / "dets"
    shutil.copytree(root / "dets", dets)
    (dets / "0" / "meta.json").write_text('{"camera": 0}')  # not a frame file: not read, not counted
    assert [f.index for f in load_user_frames(dets, cams)] == list(SHELF_FRAMES)
    before = detection_file_stats(dets, cams)
    import os
    import time
    time.sleep(0.01)
    src = dets / "1" / "shelf_000000000305_keypoints.json"
    st = src.stat()
    src.rename(dets / "1" / "shelf_000000000306_keypoints.json")  # same size and file time, another frame
    os.utime(dets / "1" / "shelf_000000000306_keypoints.json", ns=(st.st_atime_ns, st.st_mtime_ns))
    assert detection_file_stats(dets, cams) != before


def test_a_file_as_openpose_writes_it(tmp_path):
    """OpenPose 1.7's --write_json document (every key it writes; face, hands and 3D empty) is read."""
    body = [0.0] * 75
    body[3:6] = [512.25, 300.5, 0.91]  # neck
    body[24:27] = [515.0, 480.0, 0.88]  # mid-hip
    doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": body, "face_keypoints_2d": [],
                                       "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": [],
                                       "pose_keypoints_3d": [], "face_keypoints_3d": [],
                                       "hand_left_keypoints_3d": [], "hand_right_keypoints_3d": []}]}
    for cam in ("a", "b"):
        (tmp_path / cam).mkdir()
        (tmp_path / cam / "video_000000000007_keypoints.json").write_text(json.dumps(doc, indent=1))
    frames = read_openpose_folders([tmp_path / "a", tmp_path / "b"])
    poses = frames[7][0].poses
    assert poses.shape == (1, 15, 3)
    np.testing.assert_allclose(poses[0, 0], [512.25, 300.5, 0.91])  # Panoptic-15 neck
    np.testing.assert_allclose(poses[0, 2], [515.0, 480.0, 0.88])  # mid-hip
    assert (poses[0, 3:, 2] == 0).all()  # the joints OpenPose left at (0, 0, 0) are missing


def _easymocap_annots(root, openpose_root, frames):
    """The OpenPose folders' people written as EasyMocap's annots (``<camera>/<frame:06d>.json``, keypoints as
    (25, 3) lists, a bbox and personID as EasyMocap writes them)."""
    for cam in sorted(p for p in (openpose_root / "dets").iterdir()):
        folder = root / cam.name
        folder.mkdir(parents=True)
        for f in frames:
            people = json.loads((cam / f"shelf_{f:012d}_keypoints.json").read_text())["people"]
            annots = []
            for i, person in enumerate(people):
                kp = np.asarray(person["pose_keypoints_2d"]).reshape(25, 3)
                seen = kp[kp[:, 2] > 0]
                bbox = [*seen[:, :2].min(0), *seen[:, :2].max(0), 1.0] if len(seen) else [0, 0, 0, 0, 0]
                annots.append({"bbox": [float(x) for x in bbox], "personID": i, "keypoints": kp.tolist(),
                               "isKeyframe": False})
            doc = {"filename": f"images/{cam.name}/{f:06d}.jpg", "height": 776, "width": 1032, "annots": annots,
                   "isKeyframe": False}
            (folder / f"{f:06d}.json").write_text(json.dumps(doc))


def test_easymocap_annots_and_calibration_give_the_openpose_result(shelf_openpose, tmp_path):
    """An EasyMocap project (intri.yml / extri.yml and annots/<camera>/<frame>.json) predicts the people that
    the same detections in OpenPose's folders and the VoxelPose calibration give."""
    from dispose.data.calibration import load_calibration
    from test_data_calibration_tools import write_easymocap
    shelf, root = shelf_openpose
    cams = load_calibration(shelf / "calibration_shelf.json", image_size=SHELF_SIZE)
    write_easymocap(cams, tmp_path / "calib")
    _easymocap_annots(tmp_path / "annots", root, SHELF_FRAMES)
    (tmp_path / "annots" / "0" / "meta.json").write_text("{}")  # not a frame file
    assert detect_layout(tmp_path / "annots", cams) == "openpose"
    got = load_user_frames(tmp_path / "annots", cams)
    want = load_user_frames(root / "dets", cams)
    assert [f.index for f in got] == list(SHELF_FRAMES)
    for g, w in zip(got, want):
        for gv, wv in zip(g.views, w.views):
            np.testing.assert_allclose(gv.poses, wv.poses, atol=1e-9)
    assert main(["predict", "--calibration", str(tmp_path / "calib" / "intri.yml"), "--detections",
                 str(tmp_path / "annots"), "--out", str(tmp_path / "a.json"), "--method", "mvpose"]) == 0
    assert main(["predict", "--calibration", str(shelf / "calibration_shelf.json"), "--image-size", "1032x776",
                 "--detections", str(root / "dets"), "--out", str(tmp_path / "b.json"), "--method", "mvpose"]) == 0
    a, b = read_predictions(tmp_path / "a.json"), read_predictions(tmp_path / "b.json")
    assert [len(p.poses) for p in a] == [len(p.poses) for p in b]
    for pa, pb in zip(a, b):
        np.testing.assert_allclose(pa.poses, pb.poses, atol=0.05)  # the calibration in metres, to 17 digits


@pytest.mark.parametrize("annots, field, match", [
    ([{"personID": 0}], "annots[0]", "an annotation without keypoints"),
    ([{"keypoints": [[1, 2, 1]] * 19}], "annots[0].keypoints", "57 keypoint numbers: neither BODY_25"),
    ([{"keypoints": [[1, 2, 1]] * 25}, {"keypoints": [[1, 2, 1]] * 17}], "annots", "two keypoint models"),
    ([{"keypoints": [[1.0] * 25] * 3}], "annots[0].keypoints", "keypoints are not one \\[x, y, confidence\\] per joint"),
])
def test_malformed_easymocap_annots_name_the_file_and_field(tmp_path, annots, field, match):
    folder = tmp_path / "0"
    folder.mkdir()
    (folder / "000003.json").write_text(json.dumps({"filename": "x.jpg", "annots": annots}))
    with pytest.raises(DisposeInputError, match=match) as e:
        read_openpose_folders([folder])
    assert e.value.field == field and e.value.file.endswith("000003.json")


def test_easymocap_and_openpose_files_in_one_folder(tmp_path):
    """A document with both lists is refused; OpenPose files beside EasyMocap-named ones: the latter are named as
    not read."""
    folder = tmp_path / "0"
    folder.mkdir()
    (folder / "000001.json").write_text(json.dumps({"people": [], "annots": [{"keypoints": [[1, 2, 1]] * 25}]}))
    with pytest.raises(DisposeInputError, match="holds both 'people' \\(OpenPose\\) and 'annots'"):
        read_openpose_folders([folder])
    (folder / "v_000000000000_keypoints.json").write_text(json.dumps({"version": 1.3, "people": [BODY25_PERSON]}))
    with pytest.warns(UserWarning, match="1 EasyMocap-named frame file\\(s\\) \\(e.g. 000001.json\\) beside OpenPose"):
        assert list(read_openpose_folders([folder])) == [0]


def test_frame_folders_named_unlike_the_cameras_are_named_in_the_error(tmp_path):
    """Pose2Sim names its OpenPose folders cam01_json, ...: the error names them and the renaming to do."""
    from test_data_calibration_tools import _rig
    for name in ("cam01_json", "cam02_json", "cam03_json"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "v_000000000000_keypoints.json").write_text(json.dumps({"version": 1.3, "people": []}))
    with pytest.raises(DisposeInputError, match="the folder has frame folders cam01_json/, cam02_json/, cam03_json/, "
                                                "which no camera's name or index matches: rename them"):
        detect_layout(tmp_path, _rig(3))
