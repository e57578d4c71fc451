"""Stage I evaluation helpers: GT roots, oracle detection ids, scoring, sampler variants (synthetic, fast)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.assignment.diffusion import embed, time_grid
from dispose.assignment.hypergraph import HypergraphConfig
from dispose.assignment.model import Stage1Config, Stage1Model, collate, prepare_frame
from dispose.assignment.sinkhorn import build_plan, run_sinkhorn
from dispose.data.frames import Frame, GroundTruth, ViewDetections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.evaluation.stage1_eval import (FrameResult, associate_variant, detection_ids, gt_roots,
                                            oracle_detection_ids, sample_variant, score_roots_and_association,
                                            stage1_frame_result, with_sampling)

TINY = replace(Stage1Config.cpu(width=32), hypergraph=HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled"))


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tiny_model() -> Stage1Model:
    torch.manual_seed(0)
    return Stage1Model(TINY).eval()


@pytest.fixture(scope="module")
def scenes():
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=5, seed=3), 3)
    return frames, [prepare_frame(f, TINY) for f in frames]


def test_gt_roots_panoptic_and_shelf():
    p15 = np.arange(2 * 15 * 3, dtype=float).reshape(2, 15, 3)
    vis = np.ones((2, 15), bool)
    vis[1, 2] = False
    roots, valid = gt_roots(GroundTruth(p15, vis, np.arange(2)))
    np.testing.assert_array_equal(roots, p15[:, 2])
    assert valid.tolist() == [True, False]
    s14 = np.zeros((1, 14, 3))
    s14[0, 2], s14[0, 3] = [100.0, 0.0, 900.0], [300.0, 20.0, 1000.0]  # r_hip, l_hip
    vis14 = np.ones((1, 14), bool)
    roots, valid = gt_roots(GroundTruth(s14, vis14, np.arange(1), "shelf14"))
    np.testing.assert_allclose(roots, [[200.0, 10.0, 950.0]])
    vis14[0, 3] = False
    assert not gt_roots(GroundTruth(s14, vis14, np.arange(1), "shelf14"))[1][0]
    with pytest.raises(DisposeInputError):
        gt_roots(GroundTruth(s14, vis14, np.arange(1), "coco17"))


def _oracle_frame(ring_cameras, shuffle: bool) -> tuple[Frame, list[np.ndarray]]:
    """Two GT people projected exactly, in a permuted order per view, plus one far false positive."""
    f = generate_frames(SceneConfig(num_people=(2, 2), num_views=5, rig="real", seed=1), 1,
                        cameras=ring_cameras)[0]
    gt = replace(f.gt, ids=np.array([7, 9]))
    uv = ring_cameras.project(torch.as_tensor(gt.poses))[0].numpy()  # (V, 2, 15, 2)
    views, want = [], []
    for v in range(5):
        order = [1, 0] if (shuffle and v % 2) else [0, 1]
        det = np.concatenate([uv[v][order], np.ones((2, 15, 1))], -1)
        fp = np.concatenate([np.full((1, 15, 2), 5.0), np.ones((1, 15, 1))], -1)  # a corner, far from both
        views.append(ViewDetections(poses=np.concatenate([det, fp]), source_joint_set="panoptic15"))
        want.append(np.array([gt.ids[order[0]], gt.ids[order[1]], -1]))
    return replace(f, views=tuple(views), gt=gt), want


def test_oracle_detection_ids_hand_case(ring_cameras):
    frame, want = _oracle_frame(ring_cameras, shuffle=True)
    got = oracle_detection_ids(frame)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    ids, source = detection_ids(frame)  # no simulator ids -> the oracle matching
    assert source == "oracle matching" and all((a == b).all() for a, b in zip(ids, want))


def test_detection_ids_prefers_simulator_ids(scenes):
    frame = scenes[0][0]
    ids, source = detection_ids(frame)
    assert source == "simulator"
    assert all((a == np.asarray(v.person_ids)).all() for a, v in zip(ids, frame.views))


def test_score_roots_and_association_hand_case(ring_cameras):
    frame, _ = _oracle_frame(ring_cameras, shuffle=False)
    roots = gt_roots(frame.gt)[0]
    good = FrameResult(roots + [[0.0, 0.0, 10.0]], np.array([0.9, 0.8]), np.array([[0] * 5, [1] * 5]))
    s = score_roots_and_association([frame], [good])
    assert s.root.ap[25] == pytest.approx(1.0, abs=1e-4) and abs(s.root.mde - 10.0) < 1e-9 and s.root.recall500 == 1.0
    assert s.association.correct_edge_rate == 1.0 and s.association.frame_error_rate == 0.0
    mixed = FrameResult(roots, np.array([0.9, 0.8]), np.array([[0, 1, 0, 0, 0], [2, -1, -1, -1, -1]]))
    s = score_roots_and_association([frame], [mixed])
    assert s.association.num_edges_mixed == 1 and s.association.num_edges_with_unknown == 1
    assert s.association.correct_edge_rate == 0.0 and s.association.frame_error_rate == 1.0
    with pytest.raises(DisposeInputError):
        score_roots_and_association([frame], [])


def test_with_sampling_shares_weights_and_leaves_model_alone(tiny_model):
    m = with_sampling(tiny_model, steps=3, sinkhorn_iters=8)
    assert m.cfg.diffusion.sampling_steps == 3 and m.cfg.sinkhorn.num_iters == 8 and m.cfg.sinkhorn.num_iters_step == 4
    assert tiny_model.cfg.diffusion.sampling_steps == 10 and tiny_model.cfg.sinkhorn.num_iters == 4
    assert m.denoiser is tiny_model.denoiser
    assert with_sampling(tiny_model, sinkhorn_iters=1).cfg.sinkhorn.num_iters_step == 1


def test_projected_variant_equals_the_model(tiny_model, scenes):
    _, prepared = scenes
    mine, _ = associate_variant(tiny_model, prepared, "projected")
    ref = tiny_model.associate_prepared(prepared)
    for a, b in zip(mine, ref):
        torch.testing.assert_close(a.x0, b.x0)
        assert torch.equal(a.association.edges, b.association.edges)
    r = stage1_frame_result(mine[0])
    assert r.roots.shape == (r.scores.shape[0], 3) and r.edges.shape[1] == 5


def test_one_step_unconstrained_is_one_call_from_ones(tiny_model, scenes):
    """With 1 DDIM step (t = 999 -> 0, alpha_bar(0) = 1) the unconstrained sampler is Pi(embed(f(x = 1, 999)))."""
    batch = collate([p.graph for p in scenes[1]], TINY)
    m = with_sampling(tiny_model, steps=1)
    got = sample_variant(m, batch, "unconstrained")
    with torch.inference_mode():
        t = torch.full((batch.num_frames,), 999, dtype=torch.long)
        raw = m.denoise(m.encode_nodes(batch), batch, torch.ones(batch.support.num_edges), t)
        want = run_sinkhorn(build_plan(batch.support, TINY.sinkhorn), embed(raw.double().clamp(-30, 30)),
                            TINY.sinkhorn.num_iters).exp()
    torch.testing.assert_close(got, want)


@pytest.mark.parametrize("variant", ["direct", "direct-open-gate", "unconstrained"])
def test_variants_give_projected_masses(tiny_model, scenes, variant):
    batch = collate([p.graph for p in scenes[1]], TINY)
    x0 = sample_variant(tiny_model, batch, variant)
    assert x0.shape == (batch.support.num_edges,) and torch.isfinite(x0).all()
    assert float(x0.min()) >= 0.0 and float(x0.max()) <= 1.0 + 1e-6
    with pytest.raises(DisposeInputError):
        sample_variant(tiny_model, batch, "nope")


def test_direct_gate_choice_matters(tiny_model, scenes):
    batch = collate([p.graph for p in scenes[1]], TINY)
    a, b = sample_variant(tiny_model, batch, "direct"), sample_variant(tiny_model, batch, "direct-open-gate")
    assert not torch.allclose(a, b)  # alpha_bar(0) = 1 closes the cue gate, alpha_bar = 0 opens it


def test_annotated_edges_drops_only_all_unknown_edges():
    from dispose.evaluation.stage1_eval import annotated_edges
    ids = [np.array([3, -1]), np.array([-1, 3])]
    edges = np.array([[0, 1], [1, 0], [1, -1], [-1, 1]])
    np.testing.assert_array_equal(annotated_edges(edges, ids), [[0, 1], [-1, 1]])
    assert annotated_edges(np.zeros((0, 2), np.int64), ids).shape == (0, 2)


def test_associate_variant_restores_the_mode_and_refuses_empty_batches(scenes):
    torch.manual_seed(0)
    model = Stage1Model(TINY).train()
    _, prepared = scenes
    outs, _ = associate_variant(model, prepared[:1], "direct")
    assert model.training and len(outs) == 1  # sampled in eval mode, given back in train mode
    for bad in (0, -3, 2.5):
        with pytest.raises(DisposeInputError, match="batch_size"):
            associate_variant(model, prepared, "projected", batch_size=bad)
        with pytest.raises(DisposeInputError, match="batch_size"):
            model.associate(scenes[0], batch_size=bad)


def test_unconstrained_step_is_the_deterministic_ddim_update(tiny_model, scenes):
    """Two unconstrained steps equal the DDIM formula written out (eta = 0, no projection between)."""
    batch = collate([p.graph for p in scenes[1]], TINY)
    m = with_sampling(tiny_model, steps=2)
    got = sample_variant(m, batch, "unconstrained")
    d, ab = m.cfg.diffusion, m.alpha_bar.double()
    with torch.inference_mode():
        feat = m.encode_nodes(batch)
        u = torch.zeros(batch.support.num_edges, dtype=torch.float64)
        grid = [int(t) for t in time_grid(d)]
        for t, t_next in zip(grid[:-1], grid[1:]):
            tt = torch.full((batch.num_frames,), t, dtype=torch.long)
            u_hat = m.denoise(feat, batch, u.exp().float(), tt).double().clamp(-d.clip, d.clip)
            eps = (u - ab[t].sqrt() * u_hat) / (1 - ab[t]).sqrt()
            u = embed(ab[t_next].sqrt() * u_hat + (1 - ab[t_next]).sqrt() * eps, d)
        want = run_sinkhorn(build_plan(batch.support, TINY.sinkhorn), u, TINY.sinkhorn.num_iters).exp()
    torch.testing.assert_close(got, want)
