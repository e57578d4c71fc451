"""Placing people on the floor: yaw about the root, area bounds, minimum distance."""
import numpy as np
import pytest

from dispose.data.synthetic.placement import place_people, recentre, yaw_matrices
from dispose.data.synthetic.poses import sample_local_poses
from dispose.errors import DisposeInputError


def test_yaw_keeps_shape_and_height(rng):
    local = sample_local_poses(rng, 6)
    out = place_people(rng, local, area_mm=(3000.0, 3000.0))
    np.testing.assert_allclose(out[..., 2], local[..., 2])
    rel_in = local - local[:, 2:3]
    rel_out = out - out[:, 2:3]
    np.testing.assert_allclose(np.linalg.norm(rel_in, axis=-1), np.linalg.norm(rel_out, axis=-1), atol=1e-9)


def test_min_root_distance(rng):
    local = sample_local_poses(rng, 8)
    for _ in range(20):
        out = place_people(rng, local, area_mm=(4000.0, 4000.0), min_root_distance_mm=800.0)
        roots = out[:, 2, :2]
        d = np.linalg.norm(roots[:, None] - roots[None], axis=-1) + np.eye(8) * 1e9
        assert d.min() >= 800.0
        assert np.abs(roots).max() <= 2000.0


def test_impossible_placement_is_reported(rng):
    with pytest.raises(DisposeInputError, match="area_mm"):
        place_people(rng, sample_local_poses(rng, 10), area_mm=(500.0, 500.0), min_root_distance_mm=1000.0)


def test_helpers():
    R = yaw_matrices(np.array([np.pi / 2]))
    np.testing.assert_allclose(R[0] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    x = np.arange(2 * 15 * 3, dtype=float).reshape(2, 15, 3)
    r = recentre(x)
    np.testing.assert_array_equal(r[:, 2, :2], 0.0)
    np.testing.assert_array_equal(r[..., 2], x[..., 2])
