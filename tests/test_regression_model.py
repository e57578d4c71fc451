"""Stage II model: forward shapes, refine, roots, checkpoint round trip, the shipped checkpoint."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.regression.encoder import KeypointEncoderConfig
from dispose.regression.model import (DEFAULT_CHECKPOINT_DIR, DEFAULT_WEIGHTS_NAME, Stage2Config, Stage2Inputs,
                                      Stage2Model, load_stage2, make_stage2_refiner, roots_from_poses,
                                      stack_detections, with_decoder)
from dispose.regression.prior import place_prior

torch.set_num_threads(1)  # faster than 2 on the shared 2-core machine


def _tiny_config() -> Stage2Config:
    return with_decoder(Stage2Config.fast(), dropout=0.0)


def _scene(V: int, P: int, seed: int = 0, image=(320, 240)):
    g = torch.Generator().manual_seed(seed)
    ang = torch.arange(V, dtype=torch.float64) * (2 * math.pi / V)
    eye = torch.stack([4000 * ang.cos(), 4000 * ang.sin(), torch.full_like(ang, 1500.0)], -1)
    cams = Cameras.from_lookat(eye, torch.tensor([[0.0, 0.0, 900.0]]).expand(V, 3), 300.0, image)
    roots = torch.cat([(torch.rand(P, 2, generator=g, dtype=torch.float64) - 0.5) * 1500,
                       torch.full((P, 1), 900.0, dtype=torch.float64)], -1)
    poses = place_prior(roots) + 30 * torch.randn(P, 15, 3, generator=g, dtype=torch.float64)
    uv, _ = cams.project(poses)
    kp = torch.cat([uv, torch.full((V, P, 15, 1), 0.9, dtype=torch.float64)], -1).float()
    return cams, kp, roots, poses


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Stage2Model(_tiny_config()).eval()


@pytest.mark.parametrize("V,P", [(2, 0), (2, 1), (3, 5), (4, 2), (5, 4), (6, 3)])
def test_forward_shapes(model, V, P):
    cams, kp, roots, _ = _scene(V, P)
    kp = kp if P else torch.zeros(V, 1, 15, 3)
    with torch.no_grad():
        outs = model(cams, kp, roots)
    if P == 0:
        assert outs == []
        return
    assert len(outs) == model.cfg.decoder.num_layers
    for out in outs:
        assert out.points.shape == (P, 15, 3) and out.reprojected.shape == (V, P, 15, 2)
        assert torch.isfinite(out.points).all()
    ref = model.refine(Stage2Inputs(cams, kp), roots)
    assert ref.poses.shape == (P, 15, 3) and ref.valid.shape == (P, 15)
    assert torch.allclose(ref.poses, outs[-1].points)  # eval mode: refine == forward


def test_refine_empty_and_invalid_roots(model):
    cams, kp, roots, _ = _scene(3, 2)
    empty = model.refine(Stage2Inputs(cams, kp), np.zeros((0, 3)))
    assert empty.poses.shape == (0, 15, 3) and empty.layers == []
    r = roots.clone()
    r[1] = float("nan")
    out = model.refine(Stage2Inputs(cams, kp), r)
    assert not out.valid[1].any() and out.valid[0].any()
    assert torch.isfinite(out.poses).all()


def test_refine_chunks_more_people_than_instances():
    torch.manual_seed(0)
    m = Stage2Model(with_decoder(_tiny_config(), max_instances=2))
    cams, kp, roots, _ = _scene(3, 5)
    out = m.refine(Stage2Inputs(cams, kp), roots)
    assert out.poses.shape == (5, 15, 3)
    assert out.layers[0].reprojected.shape == (3, 5, 15, 2)


def test_refine_training_mode_restored(model):
    cams, kp, roots, _ = _scene(3, 1)
    model.train()
    model.refine(Stage2Inputs(cams, kp), roots)
    assert model.training
    model.eval()


def test_roots_from_poses_hand_case():
    poses = np.zeros((3, 15, 3))
    poses[:, 2] = [100.0, 0.0, 900.0]
    poses[:, 6] = [0.0, 100.0, 900.0]
    poses[:, 12] = [0.0, 300.0, 1000.0]
    valid = np.ones((3, 15), bool)
    valid[1, 2] = False  # root missing -> hip midpoint
    valid[2, [2, 6]] = False  # root and a hip missing -> invalid
    roots, ok = roots_from_poses(poses, valid)
    np.testing.assert_allclose(roots[0], [100.0, 0.0, 900.0])
    np.testing.assert_allclose(roots[1], [0.0, 200.0, 950.0])
    assert ok.tolist() == [True, True, False]


def test_stack_detections_pads_and_checks():
    out = stack_detections([np.ones((2, 15, 3)), np.zeros((0, 15, 3))])
    assert out.shape == (2, 2, 15, 3) and out.dtype == torch.float32 and float(out[1].abs().sum()) == 0
    assert stack_detections([np.zeros((0, 15, 3))]).shape == (1, 1, 15, 3)
    with pytest.raises(DisposeInputError):
        stack_detections([np.ones((2, 17, 3))])


def test_config_mismatch_raises():
    with pytest.raises(DisposeInputError):
        Stage2Config(KeypointEncoderConfig(out_channels=32), Stage2Config.fast().decoder)


def test_checkpoint_round_trip_identical(tmp_path, model):
    from dispose.training.checkpoint import export_weights
    path = export_weights(model, model.cfg, tmp_path / "m.safetensors")
    loaded = load_stage2(path)
    cams, kp, roots, _ = _scene(4, 3, seed=1)
    a = model.refine(Stage2Inputs(cams, kp), roots)
    b = loaded.refine(Stage2Inputs(cams, kp), roots)
    assert torch.equal(a.poses, b.poses) and torch.equal(a.valid, b.valid)
    assert loaded.cfg == model.cfg


def test_load_errors(tmp_path, model):
    with pytest.raises(DisposeInputError):
        load_stage2(tmp_path)  # empty folder
    from dispose.training.checkpoint import export_weights
    path = export_weights(model, model.cfg, tmp_path / "m.safetensors")
    path.with_suffix(".yaml").unlink()
    with pytest.raises(DisposeInputError, match="config"):
        load_stage2(path)


def test_shipped_checkpoint_loads_and_is_small():
    weights = DEFAULT_CHECKPOINT_DIR / DEFAULT_WEIGHTS_NAME
    assert weights.is_file() and weights.with_suffix(".yaml").is_file()
    assert weights.stat().st_size < 5 * 2**20
    m = load_stage2()
    assert not m.training
    cams, kp, roots, _ = _scene(5, 2, image=(1032, 776))
    out = m.refine(Stage2Inputs(cams, kp), roots)
    assert torch.isfinite(out.poses).all()


def test_refiner_accepts_prediction_like(model, tmp_path):
    from dispose.training.checkpoint import export_weights
    path = export_weights(model, model.cfg, tmp_path / "m.safetensors")
    refiner = make_stage2_refiner(path)
    cams, kp, roots, poses = _scene(3, 3)
    pred = SimpleNamespace(poses=poses.numpy(), scores=np.array([0.9, 0.8, 0.7]), valid=np.ones((3, 15), bool))
    out = refiner(Stage2Inputs(cams, kp), pred)
    assert out.poses.shape == (3, 15, 3) and out.scores.tolist() == [0.9, 0.8, 0.7]
    direct = refiner(Stage2Inputs(cams, kp), poses.numpy()[:, 2])
    np.testing.assert_allclose(direct.poses, out.poses)
    with pytest.raises(DisposeInputError):
        refiner(Stage2Inputs(cams, kp), np.zeros((3, 4)))
