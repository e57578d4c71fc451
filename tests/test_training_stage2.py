"""Stage II training: pseudo-label samples, no ground truth, loss decrease, train_stage2 end to end."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.data.synthetic import DetectionNoiseConfig, SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.regression.augment import AugmentConfig
from dispose.regression.model import Stage2Model, load_stage2, stack_detections, with_decoder
from dispose.solvers.mvpose import solve_mvpose
from dispose.solvers.pseudo_labels import label_frame
from dispose.training.loop import TrainConfig
from dispose.training.schedule import OptimConfig
from dispose.regression.anchors import gather_anchors
from dispose.training.stage2 import (Stage2DataConfig, select_pseudo_people, Stage2TrainConfig, PseudoLabelSource, make_sample,
                                     match_roots, stage2_loss, strip_ground_truth, train_stage2)

torch.set_num_threads(1)  # faster than 2 on the shared 2-core machine


class _Poison:
    """Ground truth that fails the test if anything reads it."""

    def __getattr__(self, name):
        raise AssertionError(f"ground truth was read ({name})")


def _cfg(**kw) -> Stage2TrainConfig:
    base = Stage2TrainConfig(data=Stage2DataConfig(views=(3, 3), num_people=(1, 2), rig="ring",
                                                   pose_source="procedural", min_person_joints=10),
                             model=with_decoder(Stage2TrainConfig().model, dropout=0.0))
    return replace(base, **kw)


def _frames(n=2, seed=5, views=3, people=(2, 2)):
    scene = SceneConfig(num_people=people, num_views=views, seed=seed,
                        noise=replace(DetectionNoiseConfig(), false_positive_rate=0.0, person_miss_prob=0.0))
    return generate_frames(scene, n)


def test_strip_ground_truth_removes_gt_and_identities():
    f = strip_ground_truth(_frames(1)[0])
    assert f.gt is None and all(v.person_ids is None for v in f.views)
    assert "activities" not in f.meta


def test_synthetic_source_frames_have_no_gt():
    src = PseudoLabelSource(_cfg())
    f = src.synthetic_frame(3, 4)
    assert f.gt is None and f.num_views == 4 and all(v.person_ids is None for v in f.views)


def test_make_sample_from_frame_without_gt():
    frame = replace(strip_ground_truth(_frames(1)[0]), gt=_Poison())
    cfg = _cfg()
    label = label_frame(frame, solve_mvpose)
    s = make_sample(frame, label, cfg, np.random.default_rng(0))
    assert s is not None
    A, V = cfg.augment.num_slots, frame.num_views
    P = s.roots.shape[0]
    assert s.affines.shape == (A, V, 3, 3) and torch.equal(s.affines[0], torch.eye(3, dtype=s.affines.dtype).expand(V, 3, 3))
    assert s.keypoints.shape[:2] == (A, V) and s.targets.pseudo_2d.shape == (A, V, P, 15, 3)
    assert torch.allclose(s.keypoints[0], stack_detections(frame.views))  # slot 0 = identity
    # jittered pseudo roots stay near the pseudo-3D mid-hip (64 mm per coordinate)
    d = (s.roots - s.targets.pseudo_3d[:, 2, :3]).norm(dim=-1)
    assert bool((d < 6 * 64 * 3 ** 0.5).all())


def test_sample_anchors_are_the_associated_raw_detections():
    frame = replace(strip_ground_truth(_frames(1)[0]), gt=_Poison())
    cfg = _cfg()
    label = label_frame(frame, solve_mvpose)
    s = make_sample(frame, label, cfg, np.random.default_rng(0))
    people = select_pseudo_people(label, cfg.data.min_person_joints, cfg.model.decoder.max_instances)
    A, V, P = cfg.augment.num_slots, frame.num_views, s.roots.shape[0]
    assert s.anchors.shape == (A, V, P, 15, 3)
    torch.testing.assert_close(s.anchors[0], gather_anchors([v.poses for v in frame.views],
                                                            label.correspondences[people]))
    none = make_sample(frame, label, replace(cfg, model=with_decoder(cfg.model, anchor_mode="none")),
                       np.random.default_rng(0))
    assert none.anchors is None


def test_stage1_roots_are_matched_and_required():
    frame = strip_ground_truth(_frames(1)[0])
    label = label_frame(frame, solve_mvpose)
    cfg = _cfg(root_source="stage1")
    with pytest.raises(DisposeInputError):
        make_sample(frame, label, cfg, np.random.default_rng(0))
    pseudo_roots = label.poses3d[:, 2]
    s = make_sample(frame, label, cfg, np.random.default_rng(0),
                    stage1_roots=lambda f: pseudo_roots[::-1] + 10.0)
    assert s is not None
    assert float((s.roots - s.targets.pseudo_3d[:, 2, :3]).abs().max()) == pytest.approx(10.0, abs=1e-6)


def test_match_roots_hand_case():
    pseudo = np.array([[0.0, 0, 0], [1000.0, 0, 0], [5000.0, 0, 0]])
    pred = np.array([[1010.0, 0, 0], [0.0, 20, 0]])
    roots, ok = match_roots(pseudo, np.array([True, True, True]), pred, 500.0)
    assert ok.tolist() == [True, True, False]
    np.testing.assert_allclose(roots[:2], [[0.0, 20, 0], [1010.0, 0, 0]])
    assert match_roots(pseudo, np.ones(3, bool), np.zeros((0, 3)), 500.0)[1].sum() == 0


@pytest.mark.parametrize("mode, lr, first_below, factor", [("none", 3e-3, None, 0.8), ("detections", 1e-3, 10.0, 0.98)])
def test_a_few_steps_reduce_the_loss(mode, lr, first_below, factor):
    torch.manual_seed(0)
    frame = strip_ground_truth(_frames(1)[0])
    cfg = _cfg(augment=replace(AugmentConfig(), num_slots=2))
    cfg = replace(cfg, model=with_decoder(cfg.model, anchor_mode=mode))
    s = make_sample(frame, label_frame(frame, solve_mvpose), cfg, np.random.default_rng(1))
    model = Stage2Model(cfg.model)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    losses = []
    for _ in range(12):
        loss, _ = stage2_loss(model, [s], cfg.loss)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    if first_below is not None:  # anchored: the first layers start at the DLT of the detections (loss ~4, not ~100)
        assert losses[0] < first_below
    assert min(losses[-3:]) < factor * losses[0]


def test_train_stage2_end_to_end_and_resume(tmp_path):
    frames = [replace(f, gt=_Poison()) for f in _frames(2)]
    train = TrainConfig(max_steps=2, batch_size=1, log_every=1, ckpt_every=1, eval_every=0, plot_curves=False,
                        device="cpu", optim=OptimConfig(warmup_steps=1))
    cfg = _cfg(train=train, augment=replace(AugmentConfig(), num_slots=2))
    summary = train_stage2(tmp_path / "run", cfg, progress=False, frames=frames)
    assert summary.steps == 2 and np.isfinite(summary.final_loss)
    assert (tmp_path / "run" / "model.safetensors").is_file() and (tmp_path / "run" / "model.yaml").is_file()
    model = load_stage2(tmp_path / "run")
    assert model.cfg == cfg.model
    again = train_stage2(tmp_path / "run", cfg, steps=3, progress=False, frames=frames)
    assert again.start_step == 2 and again.steps == 3


def test_root_source_validation():
    with pytest.raises(DisposeInputError):
        Stage2TrainConfig(root_source="gt")
    with pytest.raises(DisposeInputError):
        Stage2DataConfig(views=(1, 3))
