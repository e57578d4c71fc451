"""Stage II model: forward shapes, refine, roots, checkpoint round trip, the shipped checkpoint."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.regression.encoder import KeypointEncoderConfig
from dispose.regression.model import DEFAULT_CHECKPOINT_DIR, DEFAULT_WEIGHTS_NAME, Stage2Config, Stage2Inputs, Stage2Model, load_stage2, roots_from_poses, stack_detections, with_decoder
from dispose.regression.refiner import make_stage2_refiner
from dispose.regression.prior import place_prior
from ring_rigs import ring_cams

torch.set_num_threads(1)  # faster than 2 on the shared 2-core machine


def _tiny_config() -> Stage2Config:
    return with_decoder(Stage2Config.fast(), dropout=0.0)


def _scene(V: int, P: int, seed: int = 0, image=(320, 240)):
    g = torch.Generator().manual_seed(seed)
    cams = ring_cams(V, 300.0, image, 900.0)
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
    poses = np.zeros((4, 15, 3))
    poses[:, 2] = [100.0, 0.0, 900.0]
    poses[:, 6] = [0.0, 100.0, 900.0]  # l_hip
    poses[:, 12] = [0.0, 300.0, 1000.0]  # r_hip
    poses[:, 3] = [0.0, 0.0, 1400.0]  # l_shoulder
    poses[:, 9] = [0.0, 400.0, 1400.0]  # r_shoulder
    valid = np.ones((4, 15), bool)
    valid[1, 2] = False  # root missing -> hip midpoint
    valid[2, [2, 6]] = False  # root and the left hip missing -> r_hip + 0.5 r (l_sh - r_sh)
    valid[3, [2, 6, 3]] = False  # ... and a shoulder too -> invalid
    roots, ok = roots_from_poses(poses, valid)
    np.testing.assert_allclose(roots[0], [100.0, 0.0, 900.0])
    np.testing.assert_allclose(roots[1], [0.0, 200.0, 950.0])
    np.testing.assert_allclose(roots[2], [0.0, 300.0 - 0.5 * 0.63 * 400.0, 1000.0])
    assert ok.tolist() == [True, True, True, False]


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


# ----------------------------------------------------------------------------- batched refinement

def _batch_case(model, dtype=torch.float32):
    """Frames of two rigs (3 and 4 views, interleaved), 0..3 people, with anchors and an invalid root."""
    cases = []
    for k, (V, P) in enumerate([(3, 2), (4, 3), (3, 0), (3, 1), (4, 1), (3, 3)]):
        cams, kp, roots, poses = _scene(V, max(P, 1), seed=k, image=(320, 240) if V == 3 else (400, 300))
        roots, poses = roots[:P], poses[:P]
        uv, _ = cams.project(poses)
        anchors = torch.cat([uv, torch.full((V, P, 15, 1), 0.8, dtype=uv.dtype)], -1)
        valid = torch.ones(P, dtype=torch.bool)
        if P == 3:
            valid[1] = False
        cases.append((Stage2Inputs(cams.to(dtype=dtype), kp), roots.to(dtype), valid, anchors.to(dtype)))
    return cases


@pytest.mark.parametrize("dtype,tol_mm", [(torch.float32, 1e-2), (torch.float64, 1e-4)])
def test_refine_batch_equals_refine_per_frame(model, dtype, tol_mm):
    m = Stage2Model(model.cfg).eval()
    m.load_state_dict(model.state_dict())
    m = m.to(dtype)
    cases = _batch_case(m, dtype)
    batch = m.refine_batch(*map(list, zip(*cases)))
    for (inputs, roots, valid, anchors), out in zip(cases, batch):
        one = m.refine(inputs, roots, valid, anchors)
        assert out.poses.dtype == dtype and out.poses.shape == one.poses.shape == (len(roots), 15, 3)
        assert torch.equal(out.valid, one.valid) and len(out.layers) == len(one.layers)
        if len(roots):
            assert float((out.poses - one.poses).abs().max()) < tol_mm
            for a, b in zip(out.layers, one.layers):
                assert a.weights.shape == b.weights.shape and torch.equal(a.view_valid, b.view_valid)
    assert float((batch[0].poses - batch[0].layers[0].points).abs().max()) > 0  # the layers did move the joints


def test_refine_batch_chunks_and_different_rigs_match_per_frame():
    torch.manual_seed(1)
    m = Stage2Model(with_decoder(_tiny_config(), max_instances=2)).eval()
    cases = [(Stage2Inputs(*_scene(V, P, seed=P)[:2]), _scene(V, P, seed=P)[2]) for V, P in [(3, 5), (4, 2), (3, 3)]]
    batch = m.refine_batch([c[0] for c in cases], [c[1] for c in cases])
    for (inputs, roots), out in zip(cases, batch):
        one = m.refine(inputs, roots)
        assert out.layers[-1].reprojected.shape == (inputs.cameras.num_views, len(roots), 15, 2)
        assert float((out.poses - one.poses).abs().max()) < 1e-2


def test_camera_groups_by_equal_rigs():
    from dispose.geometry import camera_groups, same_cameras
    a, b = _scene(3, 1)[0], _scene(4, 1)[0]
    a2 = Cameras.create(a.K.clone(), a.R.clone(), a.t.clone(), a.dist.clone(), a.image_size.clone())
    moved = Cameras.create(a.K, a.R, a.t + 1.0, a.dist, a.image_size)
    assert same_cameras(a, a2) and not same_cameras(a, moved) and not same_cameras(a, b)
    assert camera_groups([a, b, a2, moved, b]) == [[0, 2], [1, 4], [3]]


def test_refine_does_not_toggle_an_eval_model(model, monkeypatch):
    cams, kp, roots, _ = _scene(3, 2)
    monkeypatch.setattr(model, "train", lambda mode=True: pytest.fail("train() called on an eval model"))
    model.refine(Stage2Inputs(cams, kp), roots)


def test_refine_batch_length_mismatch_raises(model):
    cams, kp, roots, _ = _scene(3, 2)
    with pytest.raises(DisposeInputError):
        model.refine_batch([Stage2Inputs(cams, kp)], [roots, roots])


def test_shipped_refiner_batch_equals_per_frame_on_shelf(data_root):
    from dispose.data.shelf import load_shelf_campus
    from dispose.pipeline.methods import make_method
    frames = load_shelf_campus(data_root / "shelf", "shelf", split="test", frames=range(300, 306))
    oracle = make_method("oracle")
    preds = [oracle(f) for f in frames]
    refiner = make_stage2_refiner()
    batch = refiner.refine_batch(frames, preds)
    assert sum(len(p.poses) for p in preds) >= 6
    for f, p, out in zip(frames, preds, batch):
        one = refiner(f, p)
        assert out.poses.shape == one.poses.shape and np.array_equal(out.valid, one.valid)
        if len(one.poses):
            assert np.abs(out.poses - one.poses).max() < 1e-2
