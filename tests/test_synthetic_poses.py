"""Procedural poses: bone lengths, floor contact, left/right consistency, seeding."""
import numpy as np
import pytest

from dispose.data.skeletons import PANOPTIC15
from dispose.data.synthetic.poses import (
    BONE_RATIOS, LIMB_BONES, BodyConfig, activity_names, sample_local_poses, sample_poses)
from dispose.errors import DisposeInputError

BODY = BodyConfig()
LR_PAIRS = [(3, 9), (4, 10), (5, 11), (6, 12), (7, 13), (8, 14)]  # left, right


def _bone_bounds(name):
    if name == "nose":
        ratio_lo = np.hypot(BONE_RATIOS["nose_forward"], BONE_RATIOS["nose_up"]) * (1 - BODY.bone_jitter_max)
        ratio_hi = np.hypot(BONE_RATIOS["nose_forward"], BONE_RATIOS["nose_up"]) * (1 + BODY.bone_jitter_max)
    else:
        ratio_lo = BONE_RATIOS[name] * (1 - BODY.bone_jitter_max)
        ratio_hi = BONE_RATIOS[name] * (1 + BODY.bone_jitter_max)
    return ratio_lo * BODY.height_mm[0], ratio_hi * BODY.height_mm[1]


@pytest.mark.parametrize("activity", activity_names())
def test_bone_lengths_in_range_and_symmetric(activity, rng):
    X = sample_poses(rng, 300, activity)
    assert X.shape == (300, 15, 3) and np.isfinite(X).all()
    lengths = {}
    for (a, b), name in zip(PANOPTIC15.limbs, LIMB_BONES):
        d = np.linalg.norm(X[:, a] - X[:, b], axis=-1)
        lo, hi = _bone_bounds(name)
        assert d.min() >= lo - 1e-6 and d.max() <= hi + 1e-6, (name, d.min(), d.max(), lo, hi)
        lengths.setdefault(name, []).append(d)
    for name in ("shoulder_half", "upper_arm", "forearm", "hip_half", "thigh", "shank"):
        left, right = lengths[name]
        np.testing.assert_allclose(left, right, rtol=1e-9)


def test_lengths_vary_between_people(rng):
    X = sample_local_poses(rng, 200, "standing")
    thigh = np.linalg.norm(X[:, 6] - X[:, 7], axis=-1)
    assert thigh.std() / thigh.mean() > 0.04  # heights 1.5-1.95 m spread ~7%


@pytest.mark.parametrize("activity", ["standing", "walking", "arms_raised", "reaching"])
def test_feet_on_the_floor(activity, rng):
    X = sample_poses(rng, 500, activity)
    ankles = X[:, [8, 14], 2]
    ankle_height = BONE_RATIOS["ankle_height"] * np.array(BODY.height_mm) * [1 - BODY.bone_jitter_max,
                                                                             1 + BODY.bone_jitter_max]
    assert ankles.min(axis=1).min() >= ankle_height[0] - 1e-6
    assert ankles.min(axis=1).max() <= ankle_height[1] + 1e-6
    limit = 150.0 if activity != "walking" else 400.0  # the swing foot of a walker is lifted
    assert ankles.max() < limit
    assert (X[..., 2] > 0).all()


def test_sitting_hips_at_chair_height_and_below_standing(rng):
    sit = sample_poses(rng, 500, "sitting")[:, 2, 2]
    stand = sample_poses(rng, 500, "standing")[:, 2, 2]
    assert 300 < sit.min() and sit.max() < 700
    assert sit.mean() < stand.mean() - 250
    crouch = sample_poses(rng, 500, "crouching")[:, 2, 2]
    assert crouch.mean() < sit.mean() + 100


@pytest.mark.parametrize("activity", activity_names())
def test_left_right_limbs_never_cross(activity, rng):
    X = sample_poses(rng, 500, activity)
    left = X[:, 6, :2] - X[:, 12, :2]
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    for lj, rj in LR_PAIRS:
        lateral = np.einsum("ni,ni->n", X[:, lj, :2] - X[:, rj, :2], left)
        assert lateral.min() > 0, (activity, PANOPTIC15.joints[lj])
    # the nose is in front of the chest: (left x up) . (nose - neck) > 0 for upright activities
    if activity in ("standing", "walking", "arms_raised"):
        up = np.array([0.0, 0.0, 1.0])
        forward = np.cross(np.concatenate([left, np.zeros((500, 1))], axis=1), up)
        assert (np.einsum("ni,ni->n", X[:, 1] - X[:, 0], forward) > 0).mean() > 0.95


def test_bending_leans_forward(rng):
    X = sample_local_poses(rng, 200, "bending")
    torso = X[:, 0] - X[:, 2]
    assert (torso[:, 0] > 0.5 * np.linalg.norm(torso, axis=-1)).mean() > 0.9


def test_random_yaw_and_area(rng):
    X = sample_poses(rng, 400, "standing", area_mm=(2000.0, 1000.0), center_mm=(500.0, -200.0))
    roots = X[:, 2, :2]
    assert np.all(np.abs(roots[:, 0] - 500) <= 1000) and np.all(np.abs(roots[:, 1] + 200) <= 500)
    facing = X[:, 6, :2] - X[:, 12, :2]
    yaw = np.arctan2(facing[:, 1], facing[:, 0])
    assert np.histogram(yaw, bins=4, range=(-np.pi, np.pi))[0].min() > 60


def test_seeded_reproducibility():
    a = sample_poses(np.random.default_rng(7), 10)
    b = sample_poses(np.random.default_rng(7), 10)
    c = sample_poses(np.random.default_rng(8), 10)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_activity_list_and_errors(rng):
    acts = ["sitting", "walking", "crouching"]
    assert sample_poses(rng, 3, acts).shape == (3, 15, 3)
    assert sample_poses(rng, 0).shape == (0, 15, 3)
    with pytest.raises(DisposeInputError, match="unknown activities"):
        sample_poses(rng, 1, "dancing")
    with pytest.raises(DisposeInputError, match="activities for"):
        sample_poses(rng, 2, ["sitting"])
