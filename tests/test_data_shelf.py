"""Shelf/Campus: actorsGT.mat, splits, and the frame loader with BODY25 / VoxelPose / no detections."""
from __future__ import annotations

import numpy as np
import pytest

from dispose.data.shelf import (
    CAMPUS_TEST_FRAMES,
    SHELF_TEST_FRAMES,
    load_shelf_campus,
    read_actors_gt,
    split_frames,
)
from dispose.data.skeletons import BODY25, PANOPTIC15
from dispose.errors import DisposeInputError


@pytest.fixture(scope="module")
def shelf_gt(data_root):
    return read_actors_gt(data_root / "shelf" / "actorsGT.mat")


@pytest.fixture(scope="module")
def shelf_test(data_root):
    return load_shelf_campus(data_root / "shelf")


def test_actors_gt_counts_and_units(shelf_gt):
    assert len(shelf_gt) == 3200
    counts = [sum(a in gt.ids for gt in shelf_gt[300:601]) for a in range(4)]
    assert counts == [279, 37, 161, 33]  # README: frames with each actor present in 300..600
    gt = shelf_gt[300]
    assert gt.joint_set == "shelf14" and gt.poses.shape[1:] == (14, 3) and gt.visible.all()
    heads = np.concatenate([g.poses[:, 13, 2] for g in shelf_gt[300:601] if g.num_people])
    assert 1300 < np.median(heads) < 2000  # top of head in mm, z up
    feet = np.concatenate([g.poses[:, [0, 5], 2].ravel() for g in shelf_gt[300:601] if g.num_people])
    assert abs(np.median(feet)) < 200


def test_splits():
    assert len(SHELF_TEST_FRAMES) == 301 and SHELF_TEST_FRAMES[0] == 300 and SHELF_TEST_FRAMES[-1] == 600
    assert CAMPUS_TEST_FRAMES[:1] == (350,) and 470 in CAMPUS_TEST_FRAMES and 471 not in CAMPUS_TEST_FRAMES
    assert 650 in CAMPUS_TEST_FRAMES and 750 in CAMPUS_TEST_FRAMES and len(CAMPUS_TEST_FRAMES) == 222
    train = split_frames("shelf", "train")
    assert len(train) == 3200 - 301 and 299 in train and 300 not in train and 601 in train
    assert set(split_frames("campus", "train")).isdisjoint(CAMPUS_TEST_FRAMES)
    with pytest.raises(DisposeInputError, match="split"):
        split_frames("shelf", "val")
    with pytest.raises(DisposeInputError, match="dataset"):
        split_frames("mmor", "test")


def test_shelf_test_split_with_body25(shelf_test, shelf_gt):
    assert [f.index for f in shelf_test] == list(SHELF_TEST_FRAMES)
    for fr in shelf_test:
        assert fr.num_views == 5 and fr.cameras.num_views == 5
        assert fr.meta["detections"] == "body25"
        assert np.array_equal(fr.gt.ids, shelf_gt[fr.index].ids)
        assert np.array_equal(fr.gt.poses, shelf_gt[fr.index].poses)
        for view in fr.views:
            assert view.source_joint_set == "body25"
            assert len(view.candidates) == BODY25.num_joints and len(view.pafs) == len(BODY25.limbs)
            assert view.poses.shape[1:] == (PANOPTIC15.num_joints, 3)
    people = np.mean([v.num_detections for fr in shelf_test for v in fr.views])
    assert 1.5 < people < 5  # 2-4 people on the Shelf test frames


def test_frame_errors(data_root):
    with pytest.raises(DisposeInputError, match="frame.*5000.*0..3199"):
        load_shelf_campus(data_root / "shelf", frames=[5000])
    with pytest.raises(DisposeInputError, match="frame 100.*300..600"):
        load_shelf_campus(data_root / "shelf", frames=[100])  # no BODY25 detections for training frames
    frames = load_shelf_campus(data_root / "shelf", frames=[100], detections="none")
    assert frames[0].views[0].num_detections == 0 and frames[0].gt is not None
    with pytest.raises(DisposeInputError, match="detection source"):
        load_shelf_campus(data_root / "shelf", detections="yolo")
    with pytest.raises(DisposeInputError, match="pred_shelf"):
        load_shelf_campus(data_root / "shelf", frames=[300], detections="voxelpose")


def test_voxelpose_layout_cut(data_root, shelf_gt):
    cut = data_root / "voxelpose_format_samples" / "shelf"
    frames = load_shelf_campus(cut, frames=[0, 1, 2])
    assert [f.meta["detections"] for f in frames] == ["voxelpose"] * 3
    assert [v.num_detections for v in frames[0].views] == [3, 3, 5, 4, 4]
    assert frames[0].views[0].source_joint_set == "coco17"
    # the cut is frames 299..301 of the full ground truth, renumbered from 0
    for fr in frames:
        np.testing.assert_allclose(fr.gt.poses, shelf_gt[299 + fr.index].poses)
    with pytest.raises(DisposeInputError, match="do not exist"):
        load_shelf_campus(cut)  # the test split 300..600 is not in a 3-frame cut


def test_campus(data_root):
    frames = load_shelf_campus(data_root / "campus", dataset="campus")
    assert len(frames) == 222 and frames[0].index == 350 and frames[0].gt is None
    assert frames[0].cameras.image_size[0].tolist() == [360.0, 288.0]
    assert frames[0].meta["detections"] == "none" and frames[0].num_views == 3
    cut = load_shelf_campus(data_root / "voxelpose_format_samples" / "campus", dataset="campus", frames=range(3))
    assert [f.gt.num_people for f in cut] == [1, 1, 1]
    assert all(v.num_detections == 0 for f in cut for v in f.views)
