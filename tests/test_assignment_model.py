"""Stage I model: graph preparation, batching, edge cases, checkpoint round trip, shipped checkpoint."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.assignment.hypergraph import HypergraphConfig
from dispose.assignment.model import (Stage1Config, Stage1Model, Stage1Timing, collate,
                                      nodes_to_detections, prepare_frame)
from dispose.assignment.types import DUSTBIN
from dispose.data.frames import Frame, ViewDetections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation import AssociationEvaluator
from dispose.pipeline.learned import DEFAULT_CHECKPOINT, load_stage1, resolve_checkpoint
from dispose.training.checkpoint import export_weights

TINY = replace(Stage1Config.cpu(width=32), hypergraph=HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled"))



pytestmark = pytest.mark.usefixtures("one_thread")

def frames(V: int, K: int, n: int = 2, seed: int = 0) -> list[Frame]:
    return generate_frames(SceneConfig(num_people=(K, K), num_views=V, seed=seed), n)


@pytest.fixture(scope="module")
def tiny_model() -> Stage1Model:
    torch.manual_seed(0)
    return Stage1Model(TINY).eval()


def test_prepare_frame_shapes():
    f = frames(5, 3)[0]
    p = prepare_frame(f, TINY)
    g = p.graph
    counts = [min(v.num_detections, 10) for v in f.views]
    assert g.num_nodes == tuple(counts)
    M, E = sum(counts), g.edges.shape[0]
    assert g.edges.shape == (E, 5) and g.cue.shape == (E,)
    assert g.node_xy.shape == (M, 2) and g.node_pose.shape == (M, 15, 3) and g.node_view.shape == (M,)
    # singletons first, one per node; roots are the detections' mid-hips
    assert ((g.edges[:M] != DUSTBIN).sum(1) == 1).all()
    for v in range(5):
        det = p.det_index[v]
        assert det.shape == (counts[v],)
        torch.testing.assert_close(g.node_xy[g.node_view == v], torch.as_tensor(f.views[v].poses[det.numpy(), 2, :2]))


def test_collate_shapes_and_global_ids():
    ps = [prepare_frame(f, TINY) for f in frames(3, 2, 1) + frames(5, 3, 1)]
    b = collate([p.graph for p in ps], TINY)
    E = sum(p.graph.edges.shape[0] for p in ps)
    M = sum(sum(p.graph.num_nodes) for p in ps)
    assert b.support.edges.shape == (E, 5) and b.support.num_nodes.shape == (2, 5)
    assert (b.support.edges[: ps[0].graph.edges.shape[0], 3:] == DUSTBIN).all()  # 3-view frame padded
    assert b.layout.num_nodes == M and b.layout.num_graphs == 2 and b.cue.shape == (E,)
    assert b.canvas.shape == (8, 15, 48, 64) and int(b.node_inputs.valid.sum()) == M
    assert b.edge_offsets == (0, ps[0].graph.edges.shape[0], E)
    # the second frame's global node ids start after the first frame's nodes
    second = b.layout.inc_node[b.layout.edge_batch[b.layout.inc_edge] == 1]
    assert int(second.min()) == sum(ps[0].graph.num_nodes)


@pytest.mark.parametrize("V", [2, 3, 5, 8])
def test_runs_on_any_view_count(tiny_model, V):
    f = frames(V, 2, 1, seed=V)[0]
    out = tiny_model.associate([f])[0]
    P = out.association.num_people
    assert out.association.edges.shape == (P, V) and out.decoding.roots.shape == (P, 3)
    assert (out.association.views_per_person() >= 2).all()
    for v in range(V):  # detection rows are valid and used at most once per view
        col = out.association.edges[:, v]
        col = col[col >= 0]
        assert (col < f.views[v].num_detections).all() and col.unique().numel() == col.numel()


def test_empty_and_single_view_frames(tiny_model):
    cams = frames(4, 1, 1)[0].cameras
    empty = Frame(index=0, cameras=cams, views=tuple(ViewDetections.empty() for _ in range(4)))
    one = frames(1, 2, 1)[0]
    mixed = frames(4, 2, 1)[0]
    outs = tiny_model.associate([empty, one, mixed])
    assert outs[0].association.edges.shape == (0, 4) and outs[0].x0.numel() == 0
    assert outs[1].association.num_people == 0  # one view: nothing to associate
    assert outs[2].association.num_views == 4
    assert tiny_model.associate([empty])[0].association.num_people == 0  # a batch without any edge


def test_batching_equals_one_by_one(tiny_model):
    fs = frames(3, 2, 1, seed=3) + frames(5, 3, 1, seed=4)
    together = tiny_model.associate(fs)
    alone = [tiny_model.associate([f])[0] for f in fs]
    for a, b in zip(together, alone):
        torch.testing.assert_close(a.x0, b.x0, rtol=1e-4, atol=1e-7)
        assert torch.equal(a.association.edges, b.association.edges)


def test_top_k_nodes_map_back_to_detection_rows(tiny_model):
    f = frames(3, 2, 1)[0]
    rng = np.random.default_rng(0)
    extra = rng.uniform(0, 500, (10, 15, 3))
    extra[..., 2] = 0.05  # 10 weak false positives, cut by the 10-slot limit
    views = list(f.views)
    views[0] = ViewDetections(poses=np.concatenate([extra, views[0].poses]))
    p = prepare_frame(replace(f, views=tuple(views)), TINY)
    assert p.graph.num_nodes[0] == 10
    assert set(p.det_index[0].tolist()) >= set(range(10, 10 + f.views[0].num_detections))
    edges = torch.tensor([[0, 1, DUSTBIN], [DUSTBIN, 0, 0]])
    det = nodes_to_detections(edges, p.det_index)
    assert det[0, 0] == p.det_index[0][0] and det[0, 2] == DUSTBIN and det[1, 1] == p.det_index[1][0]


def test_timing_split(tiny_model):
    t = Stage1Timing()
    tiny_model.associate(frames(5, 2, 2), timing=t)
    ms = t.ms_per_frame()
    assert t.frames == 2 and all(ms[k] > 0 for k in Stage1Timing.PARTS)
    assert ms["total"] == pytest.approx(sum(ms[k] for k in Stage1Timing.PARTS))


def test_checkpoint_round_trip(tmp_path, tiny_model):
    with torch.no_grad():
        for prm in tiny_model.parameters():
            prm.add_(0.05 * torch.randn_like(prm))  # leave the zero-initialised identity
    path = export_weights(tiny_model, TINY, tmp_path / "stage1.safetensors")
    loaded = load_stage1(tmp_path)
    assert resolve_checkpoint(path)[0] == path
    f = frames(5, 3, 1)
    a, b = tiny_model.associate(f)[0], loaded.associate(f)[0]
    assert torch.equal(a.x0, b.x0) and torch.equal(a.association.edges, b.association.edges)


def test_shipped_checkpoint_associates_synthetic_scene():
    """The shipped model on 36 frames of 5 views and 4 people (ring rigs, default detector noise).

    Measured when shipped: 142 of 146 edges correct (97.3 %) over seeds 1-3; per seed of 12 frames
    92 % (seed 1), 100 %, 100 %. The 95 % bound holds on the pool, not on every 12-frame seed.
    """
    weights, cfg = resolve_checkpoint(None)
    assert weights.parent == DEFAULT_CHECKPOINT and weights.stat().st_size < 5 * 2**20
    model = load_stage1()
    ev = AssociationEvaluator()
    for seed in (1, 2, 3):
        fs = generate_frames(SceneConfig(num_people=(4, 4), num_views=5, seed=seed), 12)
        for f, out in zip(fs, model.associate(fs)):
            ev.add_frame(out.association.edges.numpy(), [np.asarray(v.person_ids) for v in f.views])
    r = ev.result()
    assert r.num_edges >= 0.9 * 4 * 36  # finds (nearly) every person
    assert r.correct_edge_rate >= 0.95


def test_fast_preset_builds_and_runs_on_five_views():
    """``Stage1Config.fast()`` = width-32 node features + ``DenoiserConfig.fast(32, 32)`` (separable,
    cacheable), the release's 10 DDIM steps; it runs on a 5-view frame and round-trips a checkpoint."""
    cfg = Stage1Config.fast()
    assert cfg.denoiser.cue_conditioning == "separable" and cfg.denoiser.d_model == 32
    assert cfg.node_features.d_model == cfg.denoiser.node_in_dim == 32
    assert cfg.diffusion.sampling_steps == Stage1Config().diffusion.sampling_steps
    torch.manual_seed(0)
    model = Stage1Model(cfg).eval()
    f = frames(5, 3, 1, seed=5)
    out = model.associate(f)[0]
    assert out.association.edges.shape[1] == 5
    assert sum(p.numel() for p in model.parameters()) < sum(p.numel() for p in Stage1Model(Stage1Config()).parameters()) / 4


def test_prepare_frames_equals_prepare_frame_over_two_rigs():
    """The batched support build gives every frame exactly its own prepare_frame result."""
    from dispose.assignment.model import prepare_frame, prepare_frames
    from dispose.data.synthetic import SceneConfig, generate_frames
    a = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=3), 3)
    b = generate_frames(SceneConfig(num_people=(2, 3), num_views=4, seed=4), 2)
    frames = [a[0], b[0], a[1], b[1], a[2]]
    for one, many in zip([prepare_frame(f) for f in frames], prepare_frames(frames)):
        assert torch.equal(one.graph.edges, many.graph.edges)
        assert torch.allclose(one.graph.cue, many.graph.cue, atol=1e-9, rtol=0)
        assert one.graph.num_nodes == many.graph.num_nodes
        assert all(torch.equal(x, y) for x, y in zip(one.det_index, many.det_index))


def test_more_people_per_view_than_node_slots_warn():
    f = frames(3, 12, n=1, seed=4)[0]
    assert max(v.num_detections for v in f.views) > 10
    with pytest.warns(UserWarning, match="more than 10 root candidates; Stage I keeps the 10 highest"):
        p = prepare_frame(f, TINY)
    assert max(p.graph.num_nodes) == 10



@pytest.mark.parametrize("part,change,field", [
    ("denoiser", {"output_clip": 20.0}, "denoiser.output_clip"),
    ("denoiser", {"uniform_mass": 0.2}, "denoiser.uniform_mass"),
    ("sinkhorn", {"capacity": 12}, "denoiser.uniform_mass"),
])
def test_settings_that_must_agree_are_checked(part, change, field):
    """The release fixes the same N = 10 and +-30 in several fields: one changed alone is an error naming it."""
    from dispose.errors import DisposeInputError
    cfg = Stage1Config()
    with pytest.raises(DisposeInputError) as e:
        replace(cfg, **{part: replace(getattr(cfg, part), **change)})
    assert e.value.field == field
    # changed together they are fine
    replace(cfg, sinkhorn=replace(cfg.sinkhorn, capacity=12), denoiser=replace(cfg.denoiser, uniform_mass=1 / 12))
