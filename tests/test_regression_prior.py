"""Tests of the Stage II prior (mean pose, placement, yaw averaging)."""
import math

import pytest
import torch

from dispose.data.skeletons import PANOPTIC15
from dispose.errors import ShapeError
from dispose.regression.prior import MEAN_POSE_P15_MM, mean_pose_tensor, place_prior, yaw_averaged_mean_pose


def _yaw(theta):
    c, s = math.cos(theta), math.sin(theta)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_mean_pose_matches_release_heights():
    prior = mean_pose_tensor(torch.float64)
    assert prior.shape == (PANOPTIC15.num_joints, 3)
    z = dict(zip(PANOPTIC15.joints, prior[:, 2].tolist()))
    assert z["mid_hip"] == 0 and z["neck"] == 493 and z["nose"] == 653
    assert z["l_ankle"] == -668 and z["r_ankle"] == -657
    # a vertical stick: horizontal offsets are tiny
    assert prior[:, :2].abs().max() <= 24
    assert len(MEAN_POSE_P15_MM) == 15


def test_place_prior_adds_offsets_to_roots():
    roots = torch.tensor([[0.0, 0.0, 0.0], [1000.0, -500.0, 900.0]])
    poses = place_prior(roots)
    assert poses.shape == (2, 15, 3)
    assert torch.allclose(poses[1] - roots[1], mean_pose_tensor())
    assert torch.allclose(poses[:, PANOPTIC15.root], roots)
    with pytest.raises(ShapeError):
        place_prior(torch.zeros(3))


def test_yaw_average_cancels_horizontal_offsets_and_is_yaw_invariant(rng):
    base = torch.as_tensor(rng.normal(size=(15, 3)) * 300, dtype=torch.float64)
    bank = torch.stack([base @ _yaw(t).T + torch.tensor([100.0 * t, 0.0, 900.0], dtype=torch.float64)
                        for t in rng.uniform(0, 2 * math.pi, size=6)])
    mean = yaw_averaged_mean_pose(bank)
    rel_z = base[:, 2] - base[PANOPTIC15.root, 2]
    assert torch.allclose(mean[:, 2], rel_z, atol=1e-9)
    assert mean[:, :2].abs().max() < 1e-9
    # rotating the whole bank about z does not change the result
    rotated = bank @ _yaw(0.7).T
    assert torch.allclose(yaw_averaged_mean_pose(rotated), mean, atol=1e-9)


def test_yaw_average_respects_visibility_and_random_yaws_leave_residuals(rng):
    bank = torch.as_tensor(rng.normal(size=(4, 15, 3)) * 300, dtype=torch.float64)
    visible = torch.ones(4, 15, dtype=torch.bool)
    visible[0, 5] = False
    visible[1, PANOPTIC15.root] = False  # the whole pose 1 is ignored
    mean = yaw_averaged_mean_pose(bank, visible)
    rel = bank - bank[:, PANOPTIC15.root, None]
    assert torch.allclose(mean[5, 2], rel[[2, 3], 5, 2].mean())
    assert torch.allclose(mean[0, 2], rel[[0, 2, 3], 0, 2].mean())
    few = yaw_averaged_mean_pose(bank, yaws=torch.tensor([0.0, 0.3], dtype=torch.float64))
    assert few[:, :2].abs().max() > 1.0
