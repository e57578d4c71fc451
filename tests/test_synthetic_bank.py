"""Pose banks: recentring, random yaw and position, the Panoptic constructor."""
import numpy as np
import pytest

from dispose.data.synthetic.bank import PanopticBankConfig, PoseBank
from dispose.data.synthetic.poses import sample_local_poses
from dispose.errors import DisposeInputError


def test_sample_recentres_turns_and_places(rng):
    src = sample_local_poses(rng, 5) + np.array([3000.0, -2000.0, 0.0])
    bank = PoseBank.from_array(src)
    out = bank.sample(rng, 200, area_mm=(1000.0, 2000.0), center_mm=(100.0, 50.0))
    roots = out[:, 2]
    assert np.all(np.abs(roots[:, 0] - 100.0) <= 500.0) and np.all(np.abs(roots[:, 1] - 50.0) <= 1000.0)
    # every sample is a rigid yaw of one of the bank poses: same heights, same limb lengths
    rel = out - out[:, 2:3]
    src_rel = src - src[:, 2:3]
    match = [np.flatnonzero(np.all(np.abs(src[:, :, 2] - o[:, 2]) < 1e-9, axis=1)) for o in out]
    assert all(m.size == 1 for m in match)
    for o, m in zip(rel, match):
        np.testing.assert_allclose(np.linalg.norm(o, axis=-1), np.linalg.norm(src_rel[m[0]], axis=-1), atol=1e-9)
    yaw = np.arctan2(rel[:, 6, 1], rel[:, 6, 0])
    assert np.histogram(yaw, bins=4, range=(-np.pi, np.pi))[0].min() > 25


def test_seeded_and_min_distance():
    bank = PoseBank.from_array(sample_local_poses(np.random.default_rng(0), 10))
    a = bank.sample(np.random.default_rng(1), 4, min_root_distance_mm=700.0)
    b = bank.sample(np.random.default_rng(1), 4, min_root_distance_mm=700.0)
    np.testing.assert_array_equal(a, b)
    d = np.linalg.norm(a[:, None, 2, :2] - a[None, :, 2, :2], axis=-1) + np.eye(4) * 1e9
    assert d.min() >= 700.0


def test_bad_arrays():
    with pytest.raises(DisposeInputError, match="shape"):
        PoseBank(np.zeros((3, 14, 3)))
    with pytest.raises(DisposeInputError, match="at least one"):
        PoseBank(np.zeros((0, 15, 3)))
    bad = np.zeros((2, 15, 3))
    bad[1, 3, 0] = np.nan
    with pytest.raises(DisposeInputError, match="NaN"):
        PoseBank(bad)


def test_missing_panoptic_root(tmp_path):
    with pytest.raises(DisposeInputError, match="no Panoptic ground truth"):
        PoseBank.from_panoptic(tmp_path)


def test_from_panoptic_ground_truth(data_root, rng):
    if not (data_root / "panoptic").is_dir():
        pytest.skip("no panoptic data")
    bank = PoseBank.from_panoptic(data_root)
    assert len(bank) > 10
    P = bank.poses
    assert np.isfinite(P).all()
    # z is up and in mm: heads above hips above ankles, plausible sizes
    assert (P[:, 1, 2] > P[:, 2, 2]).mean() > 0.95 and (P[:, 2, 2] > P[:, [8, 14], 2].max(axis=1)).all()
    thigh = np.linalg.norm(P[:, 6] - P[:, 7], axis=-1)
    assert 300 < np.median(thigh) < 500
    assert np.percentile(P[:, [8, 14], 2].min(axis=1), 50) < 150  # ankles near the floor z = 0
    np.testing.assert_allclose(P[:, 2, :2], 0.0, atol=1e-9)
    small = PoseBank.from_panoptic(data_root, PanopticBankConfig(max_files=2))
    assert 0 < len(small) <= len(bank)
    assert bank.sample(rng, 3).shape == (3, 15, 3)
