"""Duplicate detections of one person in a view (a detector without NMS) are ignored by every method."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dispose.data.duplicates import DuplicateConfig, duplicate_mask, without_duplicates
from dispose.data.frames import ViewDetections
from dispose.data.synthetic import DetectionNoiseConfig, SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method

pytestmark = pytest.mark.usefixtures("one_thread")


def _scene():
    scene = SceneConfig(num_people=(3, 3), num_views=4, seed=2, noise=DetectionNoiseConfig.clean())
    return generate_frames(scene, 1)[0]


def _duplicated(frame, shift_px=0.5):
    views = []
    for v in frame.views:
        dup = v.poses.copy()
        dup[..., :2] += shift_px
        dup[..., 2] *= 0.9
        views.append(ViewDetections(poses=np.concatenate([v.poses, dup])))
    return replace(frame, views=tuple(views))


def test_duplicates_are_found_and_distinct_people_are_not():
    frame = _scene()
    for v in frame.views:
        assert not duplicate_mask(v.poses).any()  # three different people: no duplicate
    for v in _duplicated(frame).views:
        n = v.poses.shape[0] // 2
        assert duplicate_mask(v.poses).tolist() == [False] * n + [True] * n  # the lower-scoring copies
    far = _duplicated(frame, shift_px=40.0)
    assert not any(duplicate_mask(v.poses).any() for v in far.views)  # 40 px apart: two people


def test_one_wild_joint_makes_no_neighbour_a_duplicate():
    """One joint thousands of px off inflated the box that scales the test (neighbours became "duplicates")."""
    frame = generate_frames(SceneConfig(num_people=(8, 8), num_views=4, seed=5,
                                        noise=DetectionNoiseConfig.clean()), 1)[0]
    for v in frame.views:
        assert not duplicate_mask(v.poses).any()
        wild = v.poses.copy()
        wild[:, 7, :2] += 5000.0  # the same joint of every detection
        assert not duplicate_mask(wild).any()
        wild[0, 3, :2] = (20000.0, 20000.0)
        assert not duplicate_mask(wild).any()
    for v in _duplicated(frame).views:  # real duplicates with a wild joint are still found
        wild = v.poses.copy()
        wild[:, 7, :2] += 5000.0
        found = duplicate_mask(v.poses)
        assert found.sum() >= 6 and np.array_equal(duplicate_mask(wild), found)


@pytest.mark.parametrize("method", ["triangulate", "compose", "mvpose", "dispose-stage1", "dispose"])
def test_every_method_finds_each_person_once_despite_duplicates(method):
    frame, m = _scene(), make_method(method)
    with pytest.warns(UserWarning, match=r"camera '.+' \(and maybe others\) holds duplicate detections of one person"):
        pred = m(_duplicated(frame))
    assert pred.poses.shape[0] == m(frame).poses.shape[0] == 3
    kept = make_method(method, PipelineConfig(duplicates=DuplicateConfig(enabled=False)))(_duplicated(frame))
    assert kept.poses.shape[0] == 6  # without the rule every copy is a person of its own


def test_without_duplicates_keeps_rows_and_returns_the_frame_when_clean():
    frame = _scene()
    assert without_duplicates(frame) is frame
    dup = without_duplicates(_duplicated(frame))
    assert [v.poses.shape[0] for v in dup.views] == [2 * v.poses.shape[0] for v in frame.views]


def test_stage2_reads_the_detections_without_the_duplicates():
    frame = _scene()
    dup = replace(frame, views=(ViewDetections(poses=np.concatenate([frame.views[0].poses,
                                                                     frame.views[0].poses[:1]])),) + frame.views[1:])
    m = make_method("compose+stage2")
    with pytest.warns(UserWarning, match="duplicate detections"):
        got = m(dup)
    assert np.array_equal(got.poses, m(frame).poses)  # the exact copy changes nothing, Stage II included


@pytest.mark.parametrize("method", ["triangulate", "mvpose", "dispose-stage1", "oracle"])
def test_a_method_called_with_a_list_of_frames_says_what_it_takes(method):
    from dispose.errors import DisposeInputError
    from dispose.pipeline.methods import make_method
    frame = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 1)[0]
    with pytest.raises(DisposeInputError, match="expected one Frame, got list") as e:
        make_method(method)([frame])
    assert "predict_batch" in e.value.fix


def test_row_median_equals_numpys_median_of_the_masked_entries():
    from dispose.data.duplicates import _row_median
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.normal(size=(4, 15))
        m = rng.random((4, 15)) > rng.random()
        want = np.array([np.median(r[k]) if k.any() else 0.0 for r, k in zip(x, m)])
        np.testing.assert_allclose(_row_median(x, m), want)
