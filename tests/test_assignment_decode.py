"""Greedy rounding, root triangulation, confidence and the heatmap sampler on hand-made cases."""
from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.assignment.decode import (DecodeConfig, decode_roots, edge_scores, greedy_round, make_heatmap_sampler,
                                       merge_complementary, root_confidence, score_threshold, triangulate_roots)
from dispose.assignment.types import Hypergraph
from dispose.errors import DisposeInputError


def test_greedy_hand_case():
    edges = torch.tensor([[0, 0, -1], [0, 1, 1], [1, 1, -1], [2, -1, -1], [2, 2, 0]])
    x = torch.tensor([0.09, 0.08, 0.07, 0.1, 0.001], dtype=torch.float64)
    num_real = (edges >= 0).sum(1)
    # e3 has one real view; e1 shares view-0 node 0 with e0; e2 is free once e1 is rejected;
    # e4 scores 0.001 <= threshold
    assert greedy_round(x, torch.ones(5), edges, num_real).tolist() == [0, 2]
    cue = torch.tensor([0.5, 1.0, 1.0, 1.0, 1.0])  # e1 now beats e0 (0.08 > 0.045)
    assert greedy_round(x, cue, edges, num_real).tolist() == [1]
    assert greedy_round(x, torch.ones(5), edges, num_real, DecodeConfig(max_people=1)).tolist() == [0]
    assert greedy_round(-x, torch.ones(5), edges, num_real).tolist() == []  # clamped at 0
    assert greedy_round(x, -torch.ones(5), edges, num_real).tolist() == []
    with pytest.raises(DisposeInputError, match="cue"):
        greedy_round(x, torch.ones(4), edges, num_real)


def test_greedy_ties_keep_lower_index_and_empty_input():
    edges = torch.tensor([[0, 0], [0, 0], [1, 1]])
    assert greedy_round(torch.full((3,), 0.05), torch.ones(3), edges, torch.full((3,), 2)).tolist() == [0, 2]
    empty = torch.zeros((0, 3), dtype=torch.long)
    assert greedy_round(torch.zeros(0), torch.zeros(0), empty, torch.zeros(0, dtype=torch.long)).numel() == 0


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 5), st.integers(1, 4), st.integers(0, 30), st.randoms(use_true_random=False))
def test_greedy_properties(V, n, E, rnd):
    """Accepted edges are disjoint, valid, in descending order, and every rejected candidate conflicts."""
    edges = torch.tensor([[rnd.randrange(-1, n) for _ in range(V)] for _ in range(E)], dtype=torch.long).reshape(E, V)
    x = torch.tensor([rnd.choice([0.0, 0.001, 0.002, rnd.random() * 0.1]) for _ in range(E)])
    cue = torch.tensor([rnd.random() for _ in range(E)])
    num_real = (edges >= 0).sum(1)
    cfg = DecodeConfig(max_people=rnd.randrange(1, 6))
    chosen = greedy_round(x, cue, edges, num_real, cfg).tolist()
    score = edge_scores(x.double(), cue)
    threshold = score_threshold(score, cfg)
    assert threshold <= cfg.matcher_threshold
    used = set()
    for e in chosen:
        nodes = {(v, int(i)) for v, i in enumerate(edges[e]) if i >= 0}
        assert not nodes & used and score[e] > threshold and num_real[e] >= 2
        used |= nodes
    assert [float(score[e]) for e in chosen] == sorted((float(score[e]) for e in chosen), reverse=True)
    assert len(chosen) <= cfg.max_people
    if len(chosen) < cfg.max_people:
        for e in range(E):
            if e not in chosen and score[e] > threshold and num_real[e] >= 2:
                assert {(v, int(i)) for v, i in enumerate(edges[e]) if i >= 0} & used


ROOTS = torch.tensor([[0.0, 0.0, 900.0], [800.0, -500.0, 1000.0], [-600.0, 700.0, 950.0]], dtype=torch.float64)


def hand_graph(cams, missing=((1, 2),)):
    """All-tuple hypergraph of the ROOTS seen by ``cams``; person p is absent from view v for (p, v) in missing.

    Nodes are listed in reverse person order per view. Returns (graph, gt_edges (P, V)).
    """
    V = cams.num_views
    uv, _ = cams.project(ROOTS)  # (V, P, 2)
    node_uv, node_view, gt = [], [], torch.full((3, V), -1, dtype=torch.long)
    counts = []
    for v in range(V):
        people = [p for p in (2, 1, 0) if (p, v) not in missing]
        for i, p in enumerate(people):
            gt[p, v] = i
            node_uv.append(uv[v, p])
            node_view.append(v)
        counts.append(len(people))
    ranges = [list(range(c)) + [-1] for c in counts]
    rows = torch.tensor([r for r in itertools.product(*ranges) if sum(i >= 0 for i in r) >= 1], dtype=torch.long)
    E = rows.shape[0]
    M = len(node_uv)
    graph = Hypergraph(edges=rows, num_nodes=tuple(counts), node_uv=torch.stack(node_uv)[:, None],
                       node_score=torch.linspace(0.6, 0.9, M, dtype=torch.float64)[:, None],
                       node_view=torch.tensor(node_view), cue=torch.ones(E, dtype=torch.float64),
                       d_geom=torch.zeros(E), points=torch.zeros(E, 1, 3), num_real=(rows >= 0).sum(1))
    return graph, gt


def test_triangulate_roots_exact(ring_cameras):
    graph, gt = hand_graph(ring_cameras)
    offsets = graph.node_offsets
    g = torch.where(gt >= 0, gt + offsets, gt)
    roots = triangulate_roots(ring_cameras, graph.node_uv, graph.node_score, g)
    torch.testing.assert_close(roots, ROOTS, atol=1e-6, rtol=0)
    # one real view -> not triangulable -> zeros; dustbin entries are ignored
    single = torch.tensor([[int(offsets[0]), -1, -1, -1, -1]])
    assert torch.equal(triangulate_roots(ring_cameras, graph.node_uv[:, 0], graph.node_score[:, 0], single),
                       torch.zeros(1, 3, dtype=torch.float64))


def test_decode_roots_end_to_end(ring_cameras):
    graph, gt = hand_graph(ring_cameras)
    is_gt = (graph.edges[:, None, :] == gt[None]).all(-1).any(1)  # (E,)
    x0 = torch.where(is_gt, 0.08, 0.002).double()
    # a wrong edge joining person 0 (view 0) and person 1 (view 1) outscores person 1's and person 2's
    # edges but not person 0's, so it must be suppressed after person 0 is accepted
    wrong = ((graph.edges[:, 0] == gt[0, 0]) & (graph.edges[:, 1] == gt[1, 1]) & (graph.edges[:, 2:] == -1).all(1))
    assert int(wrong.sum()) == 1
    x0[wrong] = 0.085
    x0[(graph.edges == gt[0]).all(1)] = 0.09
    out = decode_roots(graph, x0, ring_cameras)
    assert out.edges.shape == (3, 5) and out.roots.shape == (3, 3) and out.scores.shape == (3,)
    assert {tuple(r) for r in out.edges.tolist()} == {tuple(r) for r in gt.tolist()}
    order = [next(p for p in range(3) if torch.equal(out.edges[k], gt[p])) for k in range(3)]
    torch.testing.assert_close(out.roots, ROOTS[order], atol=1e-6, rtol=0)
    assert torch.equal(graph.edges[out.edge_index], out.edges)
    # confidence without heatmaps: sqrt(edge score * mean real node score)
    sel = out.edge_index
    g = graph.global_edges()[sel]
    mean_score = torch.stack([graph.node_score[g[k][g[k] >= 0], 0].mean() for k in range(3)])
    torch.testing.assert_close(out.scores, (x0[sel] * mean_score).sqrt())


def test_confidence_with_heatmap_sampler(ring_cameras):
    graph, gt = hand_graph(ring_cameras, missing=())
    g = torch.where(gt >= 0, gt + graph.node_offsets, gt)
    score = torch.tensor([0.04, 0.09, 0.01], dtype=torch.float64)
    conf = root_confidence(score, ROOTS, graph.node_score[:, 0], g, ring_cameras, lambda uv: torch.full(uv.shape[:-1],
                                                                                                         0.5))
    torch.testing.assert_close(conf, (score * 0.5).sqrt())  # every root is visible in all 5 views
    behind = ROOTS.clone()
    behind[0] = torch.tensor([0.0, 0.0, 1e6])  # far above: outside every image
    conf = root_confidence(score, behind, graph.node_score[:, 0], g, ring_cameras, lambda uv: torch.ones(uv.shape[:-1]))
    assert conf[0] == 0 and conf[1] == pytest.approx(0.3)
    with pytest.raises(DisposeInputError, match="cameras"):
        root_confidence(score, ROOTS, graph.node_score[:, 0], g, None, lambda uv: uv[..., 0])


def test_heatmap_sampler_pixel_alignment():
    hm = torch.zeros(2, 4, 4)
    hm[0, 1, 2] = 1.0  # heatmap cell (x=2, y=1) covers image pixels x in [4, 6), y in [2, 4) of an 8x8 image
    hm[1] = 0.25
    sample = make_heatmap_sampler(hm, torch.tensor([[8, 8], [8, 8]]))
    uv = torch.tensor([[[4.5, 2.5], [0.0, 0.0]], [[3.0, 3.0], [-20.0, 3.0]]])
    out = sample(uv)
    assert out.shape == (2, 2)
    assert out[0, 0] == pytest.approx(1.0) and out[0, 1] == 0
    assert out[1, 0] == pytest.approx(0.25) and out[1, 1] == 0


def test_decode_with_real_heatmaps(ring_cameras):
    """Gaussian root heatmaps rendered at the true projections give confidence ~ sqrt(score)."""
    graph, gt = hand_graph(ring_cameras, missing=())
    is_gt = (graph.edges[:, None, :] == gt[None]).all(-1).any(1)
    x0 = torch.where(is_gt, 0.09, 0.0).double()
    W, H = 1000, 800
    stride = 4
    ys, xs = torch.meshgrid(torch.arange(H // stride), torch.arange(W // stride), indexing="ij")
    uv, _ = ring_cameras.project(ROOTS)  # (V, P, 2)
    c = (uv + 0.5) / stride - 0.5  # heatmap coordinates
    d2 = (xs[None, None] - c[..., 0, None, None]) ** 2 + (ys[None, None] - c[..., 1, None, None]) ** 2
    hm = torch.exp(-d2 / (2 * 2.0 ** 2)).amax(1).float()  # (V, h, w)
    sampler = make_heatmap_sampler(hm, ring_cameras.image_size)
    out = decode_roots(graph, x0, ring_cameras, heatmap_sampler=sampler)
    # bilinear sampling of a sigma = 2 cell Gaussian off its peak loses a few percent
    assert ((out.scores <= 0.3) & (out.scores > 0.3 * 0.95)).all()


def test_merge_complementary_hand_case():
    """(0, 0, -, -) and (-, -, 0, 0) are one person when (0, 0, 0, 0) is retained; (1, 1, -, -) and
    (-, -, 1, -) have no retained union and stay apart; (2, -, 2, -) shares view 2 with nothing chosen."""
    edges = torch.tensor([[0, 0, -1, -1], [-1, -1, 0, 0], [0, 0, 0, 0], [1, 1, -1, -1], [-1, -1, 1, -1]])
    score = torch.tensor([0.3, 0.2, 0.01, 0.25, 0.1], dtype=torch.float64)
    sel, merged = merge_complementary(torch.tensor([0, 1, 3, 4]), edges, score)
    assert sel.tolist() == [2, 3, 4]  # the union first: 0.3 + 0.2
    torch.testing.assert_close(merged, torch.tensor([0.5, 0.25, 0.1], dtype=torch.float64))
    none, _ = merge_complementary(torch.zeros(0, dtype=torch.long), edges, score)
    assert none.numel() == 0


def test_merge_chains_three_parts():
    edges = torch.tensor([[0, -1, -1], [-1, 0, -1], [-1, -1, 0], [0, 0, -1], [0, 0, 0]])
    score = torch.tensor([0.1, 0.1, 0.1, 0.0, 0.0], dtype=torch.float64)
    sel, merged = merge_complementary(torch.tensor([0, 1, 2]), edges, score)
    assert sel.tolist() == [4] and float(merged[0]) == pytest.approx(0.3)


def test_decode_merges_a_split_person_unless_disabled(ring_cameras):
    graph, gt = hand_graph(ring_cameras, missing=())
    full = (graph.edges == gt[0]).all(1)
    first = (graph.edges[:, :2] == gt[0, :2]).all(1) & (graph.edges[:, 2:] == -1).all(1)
    rest = (graph.edges[:, :2] == -1).all(1) & (graph.edges[:, 2:] == gt[0, 2:]).all(1)
    assert int(full.sum()) == int(first.sum()) == int(rest.sum()) == 1
    x0 = torch.full((graph.edges.shape[0],), 0.0005, dtype=torch.float64)
    x0[first], x0[rest] = 0.09, 0.08  # person 0 split in two parts that outscore its full edge
    for p in (1, 2):
        x0[(graph.edges == gt[p]).all(1)] = 0.07
    merged = decode_roots(graph, x0, ring_cameras)
    assert {tuple(r) for r in merged.edges.tolist()} == {tuple(r) for r in gt.tolist()}
    split = decode_roots(graph, x0, ring_cameras, DecodeConfig(merge_complementary=False))
    assert split.edges.shape[0] == 4  # the release decoding outputs person 0 twice


def test_relative_threshold_decodes_frames_whose_masses_are_all_small():
    """Large supports spread a node's mass over many edges: every score below the release's 1e-3."""
    edges = torch.tensor([[0, 0, 0], [1, 1, 1], [0, 1, -1]])
    num_real = (edges >= 0).sum(1)
    x = torch.tensor([4e-4, 3e-4, 1e-6], dtype=torch.float64)
    release = DecodeConfig(relative_threshold=0.0)
    assert greedy_round(x, torch.ones(3), edges, num_real, release).tolist() == []
    assert greedy_round(x, torch.ones(3), edges, num_real).tolist() == [0, 1]  # 1e-6 < 0.01 * 4e-4
    big = x * 1000  # a usual frame: the absolute threshold binds, as in the release
    assert greedy_round(big, torch.ones(3), edges, num_real).tolist() == \
        greedy_round(big, torch.ones(3), edges, num_real, release).tolist() == [0, 1]
