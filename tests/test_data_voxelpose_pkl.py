"""VoxelPose-layout pickles: 2D predictions, the training pose bank, and the restricted unpickler."""
from __future__ import annotations

import os
import pickle
from collections import defaultdict

import numpy as np
import pytest

from dispose.data.skeletons import to_panoptic15
from dispose.data.voxelpose_pkl import (
    read_panoptic_training_poses,
    read_voxelpose_predictions,
    safe_load_pickle,
)
from dispose.errors import DisposeInputError


@pytest.fixture
def samples(data_root):
    return data_root / "voxelpose_format_samples"


def test_shelf_predictions(samples):
    path = samples / "shelf" / "pred_shelf_maskrcnn_hrnet_coco.pkl"
    preds = read_voxelpose_predictions(path, num_views=5)
    assert sorted(preds) == [0, 1, 2]
    assert [v.num_detections for v in preds[1]] == [5, 3, 5, 4, 4]
    raw = safe_load_pickle(path)
    view = preds[0][4]
    assert view.source_joint_set == "coco17" and view.poses.shape == (4, 15, 3)
    expected = to_panoptic15(np.stack([d["pred"] for d in raw["4_0"]]), "coco17")
    np.testing.assert_allclose(view.poses, expected)
    # Panoptic-15 neck = mean of the COCO shoulders, mid-hip = mean of the hips
    first = raw["4_0"][0]["pred"]
    np.testing.assert_allclose(view.poses[0, 0, :2], first[[5, 6], :2].mean(0))
    np.testing.assert_allclose(view.poses[0, 2, :2], first[[11, 12], :2].mean(0))
    assert set(read_voxelpose_predictions(path, 5, frames=[2])) == {2}
    with pytest.raises(DisposeInputError, match="camera 0, frame 7.*0..2"):
        read_voxelpose_predictions(path, 5, frames=[7])
    with pytest.raises(DisposeInputError, match="camera 5"):
        read_voxelpose_predictions(path, 6)
    with pytest.warns(UserWarning, match=r"camera\(s\) \[4\] beyond the 4 cameras"):
        read_voxelpose_predictions(path, 4)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_voxelpose_predictions(path, [0, 2])  # a chosen subset of the rig: silent


def test_campus_predictions_are_empty(samples):
    # the sample holds keys of cameras 3 and 4 too, which Campus's 3 cameras do not have: said
    with pytest.warns(UserWarning, match=r"camera\(s\) \[3, 4\] beyond the 3 cameras of the calibration"):
        preds = read_voxelpose_predictions(samples / "campus" / "pred_campus_maskrcnn_hrnet_coco.pkl", num_views=3)
    assert sorted(preds) == [0, 1, 2]
    assert all(v.num_detections == 0 and v.poses.shape == (0, 15, 3) for vs in preds.values() for v in vs)


def test_training_poses(samples):
    for ds in ("shelf", "campus"):
        bank = read_panoptic_training_poses(samples / ds / "panoptic_training_pose.pkl")
        assert bank.poses.shape == (3, 17, 3) and bank.visible.shape == (3, 17) and bank.visible.all()
        heights = bank.poses[:, :, 2]
        assert 1300 < heights[:, 0].mean() < 1900 and heights[:, 15:].mean() < 300  # mm, z up (nose, ankles)


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo should-not-run",))


def test_restricted_unpickler_refuses_code(tmp_path):
    bad = tmp_path / "evil.pkl"
    bad.write_bytes(pickle.dumps({"0_0": [_Evil()]}))
    with pytest.raises(DisposeInputError, match="posix.system|os.system|not allowed"):
        safe_load_pickle(bad)


def test_malformed_predictions(tmp_path):
    def write(obj):
        p = tmp_path / "pred.pkl"
        p.write_bytes(pickle.dumps(obj))
        return p
    with pytest.raises(DisposeInputError, match=r"\(17, 3\)"):
        read_voxelpose_predictions(write({"0_0": [{"pred": np.zeros((15, 3))}]}), 1)
    with pytest.raises(DisposeInputError, match="NaN"):
        read_voxelpose_predictions(write({"0_0": [{"pred": np.full((17, 3), np.nan)}]}), 1)
    with pytest.raises(DisposeInputError, match="<camera>_<frame>"):
        read_voxelpose_predictions(write({"cam0": []}), 1)
    for pred in ("1 2 3", np.array([[1, 2], [3]], dtype=object)):  # a string / ragged rows: no numpy traceback
        with pytest.raises(DisposeInputError, match="not an array of numbers") as e:
            read_voxelpose_predictions(write({"0_0": [{"pred": pred}]}), 1)
        assert e.value.field == "0_0[0].pred"
    ok = read_voxelpose_predictions(write(defaultdict(list, {"0_5": [], "1_5": [{"pred": np.ones((17, 3))}]})), 2)
    assert [v.num_detections for v in ok[5]] == [0, 1]
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(DisposeInputError, match="junk.pkl"):
        safe_load_pickle(tmp_path / "junk.pkl")


def test_a_pickle_beside_coco_files_is_refused_not_read_instead(tmp_path, samples):
    """A stray pred_*.pkl in a folder of COCO files used to replace them silently."""
    import shutil

    from coco_helpers import write_coco_folder
    from dispose.data.calibration import load_calibration
    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.data.user_detections import detect_layout
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 1)
    write_coco_folder(tmp_path, frames)
    cams = load_calibration(tmp_path / "calib.json")
    assert detect_layout(tmp_path / "dets", cams) == "coco"
    shutil.copy(samples / "shelf" / "pred_shelf_maskrcnn_hrnet_coco.pkl", tmp_path / "dets")
    with pytest.raises(DisposeInputError, match="VoxelPose pickle .*pred_shelf.* and COCO") as e:
        detect_layout(tmp_path / "dets", cams)
    assert e.value.field == "--detections" and "one detector" in e.value.fix
