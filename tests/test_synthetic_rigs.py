"""Synthetic rigs: cameras look at the volume, people in it are seen, seeding."""
import numpy as np
import pytest
import torch

from dispose.data.synthetic.detection import project_np
from dispose.data.synthetic.rigs import RigConfig, dome_rig, make_rig, random_rig, ring_rig, volume_center
from dispose.errors import DisposeInputError


def _volume_points(cfg=RigConfig(), n=200):
    rng = np.random.default_rng(3)
    r = cfg.volume_radius_mm * np.sqrt(rng.random(n))
    a = rng.uniform(0, 2 * np.pi, n)
    return torch.as_tensor(np.stack([r * np.cos(a), r * np.sin(a), np.full(n, cfg.target_mm[2])], -1))


@pytest.mark.parametrize("make", [ring_rig, dome_rig])
def test_deterministic_rig_sees_target_centre(make):
    cams = make(None, 6)
    assert cams.num_views == 6 and len(set(cams.names)) == 6
    uv, depth = cams.project(torch.tensor([[0.0, 0.0, 900.0]]))
    size = cams.image_size
    np.testing.assert_allclose(uv[:, 0].numpy(), ((size - 1) / 2).numpy(), atol=1e-6)
    assert (depth > 0).all()
    assert make(None, 6).K.equal(cams.K)


@pytest.mark.parametrize("kind", ["ring", "dome", "random"])
def test_random_rigs_cover_the_volume(kind):
    rng = np.random.default_rng(0)
    pts = _volume_points()
    seen = []
    for _ in range(10):
        cams = make_rig(kind, rng, 5)
        uv, depth = project_np(cams, pts.numpy())
        seen.append(float((cams.inside_image(torch.as_tensor(uv)).numpy() & (depth > 0)).mean()))
        assert (cams.centers()[:, 2] > 0).all()
    # coverage >= 1 across the width; oblique views and look-at jitter lose a little
    assert min(seen) > 0.8 and np.mean(seen) > 0.9


def test_ring_parameters_are_used():
    cams = ring_rig(np.random.default_rng(1), 4, radius_mm=5000.0, height_mm=2000.0, focal_px=1234.0,
                    image_size=(640, 480))
    C = cams.centers().numpy()
    np.testing.assert_allclose(np.linalg.norm(C[:, :2], axis=1), 5000.0, atol=1e-6)
    np.testing.assert_allclose(C[:, 2], 2000.0, atol=1e-6)
    np.testing.assert_allclose(cams.K[:, 0, 0].numpy(), 1234.0)
    assert cams.image_size[0].tolist() == [640.0, 480.0]


def test_dome_elevations_in_range():
    cfg = RigConfig()
    cams = dome_rig(np.random.default_rng(2), 20, radius_mm=4000.0)
    rel = cams.centers().numpy() - np.asarray(cfg.target_mm)
    elev = np.rad2deg(np.arcsin(rel[:, 2] / np.linalg.norm(rel, axis=1)))
    assert elev.min() >= cfg.elevation_deg[0] - 1e-6 and elev.max() <= cfg.elevation_deg[1] + 1e-6


def test_seeding_and_distortion():
    cfg = RigConfig(dist_std=(0.05, 0.01, 0.001, 0.001))
    a = random_rig(np.random.default_rng(5), 4, cfg)
    b = random_rig(np.random.default_rng(5), 4, cfg)
    c = random_rig(np.random.default_rng(6), 4, cfg)
    assert a.R.equal(b.R) and a.dist.equal(b.dist)
    assert not torch.allclose(a.t, c.t)
    assert (a.dist[:, :4] != 0).all() and (a.dist[:, 4:] == 0).all()
    assert (ring_rig(np.random.default_rng(5), 4).dist == 0).all()


def test_volume_center_recovers_target():
    cams = ring_rig(None, 5)
    np.testing.assert_allclose(volume_center(cams), [0.0, 0.0, 900.0], atol=1e-6)
    single = ring_rig(None, 1)
    assert np.isfinite(volume_center(single)).all()


def test_bad_arguments():
    with pytest.raises(DisposeInputError, match="num_views"):
        ring_rig(None, 0)
    with pytest.raises(DisposeInputError, match="unknown rig"):
        make_rig("cube", np.random.default_rng(0), 3)
