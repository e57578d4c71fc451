"""Tests for dispose.evaluation.joints14 (hand-computed head joints for every convention)."""
from __future__ import annotations

import numpy as np
import pytest

from dispose.data.skeletons import COCO17, PANOPTIC15, SHELF14
from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import (COCO17_TO_14_LIMBS, PANOPTIC15_TO_14_LIMBS, coco17_to_14,
                                         panoptic15_to_14, release_shelf_base, release_shelf_up_weight)


def _p15() -> np.ndarray:
    pose = np.arange(45, dtype=np.float64).reshape(15, 3) * 10.0
    pose[PANOPTIC15.index("l_shoulder")] = [-100.0, 0.0, 1400.0]
    pose[PANOPTIC15.index("r_shoulder")] = [100.0, 0.0, 1400.0]
    pose[PANOPTIC15.index("neck")] = [0.0, 0.0, 1450.0]
    pose[PANOPTIC15.index("nose")] = [0.0, 100.0, 1600.0]
    return pose


def test_limb_maps_follow_joint_names():
    names = {"r_ankle", "r_knee", "r_hip", "l_hip", "l_knee", "l_ankle", "r_wrist", "r_elbow", "r_shoulder",
             "l_shoulder", "l_elbow", "l_wrist"}
    for i, (p, c) in enumerate(zip(PANOPTIC15_TO_14_LIMBS, COCO17_TO_14_LIMBS)):
        assert SHELF14.joints[i] in names
        assert PANOPTIC15.joints[p] == SHELF14.joints[i] == COCO17.joints[c]
    pose = _p15()
    out = panoptic15_to_14(pose, "shelf")
    assert np.array_equal(out[:12], pose[list(PANOPTIC15_TO_14_LIMBS)])


def test_voxelpose_heads_from_panoptic15():
    pose = _p15()  # S = (0, 0, 1400), N = E = (0, 100, 1600)
    shelf = panoptic15_to_14(pose, "shelf", "voxelpose")
    # bottom: 0.75 * (S + 0.5 (N - S)) + 0.25 * (S + E) / 2 = (0, 50, 1500)
    # top: 0.75 * (S + (0.75, 0.75, 1.5) (N - S)) + 0.25 * (2E - bottom0) = 0.75 (0,75,1700) + 0.25 (0,150,1700)
    assert shelf[12] == pytest.approx([0, 50, 1500])
    assert shelf[13] == pytest.approx([0, 93.75, 1700])
    campus = panoptic15_to_14(pose, "campus", "voxelpose")
    assert campus[12] == pytest.approx([0, 50, 1500]) and campus[13] == pytest.approx([0, 150, 1700])
    selfpose = panoptic15_to_14(pose, "campus", "selfpose3d")  # SelfPose3d uses the Shelf blend on Campus
    assert np.allclose(selfpose, shelf)


def test_release_campus_head():
    pose = _p15()  # neck (0, 0, 1450), nose (0, 100, 1600)
    out = panoptic15_to_14(pose, "campus", "dispose_release")
    bottom = np.array([0, 30, 1495.0])
    assert out[12] == pytest.approx(bottom)
    length = np.hypot(100, 150) * (265.5409 / 239.0994) * 0.8
    assert out[13] == pytest.approx(bottom + [0, 0, length])


def test_release_shelf_head_depends_on_actor():
    pose = _p15()
    bottom = np.array([0, 30, 1495.0])
    face = np.array([0, 70, 105.0]) / np.hypot(70, 105)
    for actor, w in [(0, 10.0), (1, 1.5), (2, 0.375), (3, 0.0), (7, 0.0)]:
        out = panoptic15_to_14(pose, "shelf", "dispose_release", actor_ids=actor)
        direction = face + [0, 0, w]
        assert out[12] == pytest.approx(bottom)
        assert out[13] == pytest.approx(bottom + 192.0 * direction / np.linalg.norm(direction), abs=1e-4)
    batch = panoptic15_to_14(np.stack([pose, pose]), "shelf", "dispose_release", actor_ids=np.array([0, 3]))
    assert not np.allclose(batch[0, 13], batch[1, 13])
    base = release_shelf_base(pose)
    assert np.all(base.poses14[13] == 0) and np.linalg.norm(base.face_dir) == pytest.approx(1.0)
    assert release_shelf_up_weight([-1, 0, 1, 2, 3, 4]).tolist() == [0.0, 10.0, 1.5, 0.375, 0.0, 0.0]


def test_coco17_heads():
    coco = np.zeros((17, 3))
    coco[COCO17.index("l_shoulder")] = [-100, 0, 1400]
    coco[COCO17.index("r_shoulder")] = [100, 0, 1400]
    coco[COCO17.index("l_ear")] = [-50, 20, 1580]
    coco[COCO17.index("r_ear")] = [50, 20, 1620]  # E = (0, 20, 1600)
    coco[COCO17.index("nose")] = [0, 100, 1600]
    campus = coco17_to_14(coco, "campus")
    assert campus[12] == pytest.approx([0, 10, 1500]) and campus[13] == pytest.approx([0, 30, 1700])
    shelf = coco17_to_14(coco, "shelf")
    assert shelf[12] == pytest.approx(0.75 * np.array([0, 50, 1500]) + 0.25 * np.array([0, 10, 1500]))
    assert shelf[13] == pytest.approx(0.75 * np.array([0, 75, 1700]) + 0.25 * np.array([0, 30, 1700]))
    assert np.array_equal(campus[:12], coco[list(COCO17_TO_14_LIMBS)])


def test_bad_input():
    with pytest.raises(DisposeInputError, match="actor_ids"):
        panoptic15_to_14(_p15(), "shelf", "dispose_release")
    with pytest.raises(DisposeInputError, match="head_convention"):
        panoptic15_to_14(_p15(), "shelf", "mvpose")
    with pytest.raises(DisposeInputError, match="dataset"):
        panoptic15_to_14(_p15(), "panoptic")
    with pytest.raises(DisposeInputError):
        panoptic15_to_14(np.zeros((15, 4)), "shelf")
    with pytest.raises(DisposeInputError):
        coco17_to_14(np.zeros((17, 3)), "shelf", "dispose_release")
