"""Tests of the anatomical skeleton filter (dispose.solvers.anatomy)."""
from __future__ import annotations

import numpy as np
import pytest

from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.solvers.anatomy import PANOPTIC15_BONES, AnatomyConfig, bone_zscores, filter_skeletons
from solvers_scene import TEMPLATE, random_people

L_ELBOW, L_WRIST = PANOPTIC15.index("l_elbow"), PANOPTIC15.index("l_wrist")


def test_table_means_are_inside_mvpose_limb_range():
    for bone in PANOPTIC15_BONES:
        assert bone.std_mm > 0
        if bone.is_limb:  # MvPose accepts limb bones in [0.1, 0.7] m
            assert 100 < bone.mean_mm < 700
    assert sum(b.is_limb for b in PANOPTIC15_BONES) == 8


def test_plausible_skeletons_pass_unchanged(rng):
    poses = random_people(rng, 3, joint_noise_mm=15.0)
    conf = np.full((3, 15), 0.9)
    out, c, keep, rep = filter_skeletons(poses, conf)
    assert keep.all() and np.array_equal(out, poses) and np.array_equal(c, conf)
    assert rep.implausible_bones.sum() == 0 and rep.invalidated.sum() == 0
    z, checked = bone_zscores(TEMPLATE[None], conf[:1], AnatomyConfig())
    assert checked.all() and z.max() < 1.0


def test_broken_skeleton_is_rejected(rng):
    poses = random_people(rng, 2)
    broken = poses[1].copy()
    for parent, child in ((3, 4), (9, 10), (6, 7)):  # stretch both upper arms and the left thigh x2.5
        broken[child] = broken[parent] + 2.5 * (broken[child] - broken[parent])
    poses[1] = broken
    _, _, keep, rep = filter_skeletons(poses, np.full((2, 15), 0.9))
    assert keep.tolist() == [True, False]
    assert rep.rejected_bones.tolist() == [False, True] and rep.implausible_limbs[1] >= 3


def test_single_bad_joint_is_invalidated():
    poses = TEMPLATE[None].copy()
    poses[0, L_ELBOW] += (0.0, 400.0, 0.0)  # both arm bones of the elbow become implausible
    out, conf, keep, rep = filter_skeletons(poses, np.full((1, 15), 0.9))
    assert conf[0, L_ELBOW] == 0 and np.all(out[0, L_ELBOW] == 0)
    assert (np.delete(conf[0], L_ELBOW) == 0.9).all()
    assert keep[0] and rep.invalidated[0] == 1 and rep.implausible_bones[0] == 2


def test_tie_blames_the_less_confident_joint():
    poses = TEMPLATE[None].copy()
    poses[0, L_WRIST] += (0.0, 0.0, -300.0)  # only the forearm is implausible
    conf = np.full((1, 15), 0.9)
    conf[0, L_WRIST] = 0.5
    _, c, _, _ = filter_skeletons(poses, conf)
    assert c[0, L_WRIST] == 0 and c[0, L_ELBOW] == 0.9


def test_repair_by_retriangulation():
    poses = TEMPLATE[None].copy()
    poses[0, L_ELBOW] += (0.0, 400.0, 0.0)
    asked = []

    def retriangulate(joints):
        asked.append(joints.copy())
        return TEMPLATE[None].copy(), np.full((1, 15), 0.8)

    out, conf, keep, rep = filter_skeletons(poses, np.full((1, 15), 0.9), retriangulate=retriangulate)
    assert np.nonzero(asked[0][0])[0].tolist() == [L_ELBOW]
    np.testing.assert_allclose(out[0], TEMPLATE)
    assert conf[0, L_ELBOW] == 0.8 and rep.repaired[0] == 1 and rep.invalidated[0] == 0 and keep[0]


def test_too_few_visible_joints_is_rejected():
    conf = np.full((1, 15), 0.9)
    conf[0, :4] = 0.2  # 11 visible joints < 12
    _, _, keep, rep = filter_skeletons(TEMPLATE[None], conf)
    assert not keep[0] and rep.rejected_visibility[0] and not rep.rejected_bones[0]


def test_invisible_joints_are_not_checked():
    poses = TEMPLATE[None].copy()
    poses[0, L_WRIST] += 5000.0
    conf = np.full((1, 15), 0.9)
    conf[0, L_WRIST] = 0.1
    _, c, keep, rep = filter_skeletons(poses, conf)
    assert rep.implausible_bones[0] == 0 and keep[0] and c[0, L_WRIST] == pytest.approx(0.1)


def test_bad_shapes():
    with pytest.raises(DisposeInputError, match="poses"):
        filter_skeletons(np.zeros((2, 14, 3)), np.zeros((2, 14)))


def test_non_finite_joints_are_missing_and_settings_are_checked():
    nan = np.full((1, 15, 3), np.nan)
    poses, conf, keep, _ = filter_skeletons(nan, np.ones((1, 15)))
    assert not keep[0] and np.isfinite(poses).all() and (conf == 0).all()  # a NaN skeleton is nobody
    person = TEMPLATE[None].copy()
    person[0, 5] = np.inf  # one joint: missing, the person stays
    poses, conf, keep, _ = filter_skeletons(person, np.ones((1, 15)))
    assert keep[0] and conf[0, 5] == 0 and np.isfinite(poses).all()
    for bad in ({"std_scale": 0.0}, {"sigma_threshold": float("nan")}, {"min_conf": 2.0}, {"std_scale": "1"},
                {"min_visible_joints": 12.5}):
        with pytest.raises(DisposeInputError) as e:
            AnatomyConfig(**bad)
        assert e.value.field == next(iter(bad))
