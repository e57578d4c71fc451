"""The fast hypergraph builder against a copy of the previous (view-loop, dense) algorithm.

``_reference`` is the builder as it was before the speed-up (git f2d2f0c), written plainly: dense
pre-filter tables per view pair, view-by-view growth of all partial tuples, dominant growth with
per-member error sums, dense full test over every view. The new builder must give the same
hyperedges in the same order, the same truncation flag, and the same per-edge values.
"""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_assignment_hypergraph import _scene

from dispose.assignment import hypergraph as H
from dispose.assignment import hypergraph_growth as growth
from dispose.assignment.cues import geometric_cue
from dispose.assignment.hypergraph import (
    HypergraphConfig,
    build_hypergraph,
    build_hypergraphs,
)
from dispose.assignment.hypergraph_bench import bench_scene, full_edges_found
from dispose.assignment.types import DUSTBIN
from dispose.geometry import triangulate_midpoint
from dispose.geometry.cameras import MIN_DEPTH_MM
from dispose.geometry.triangulation import MIDPOINT_TIKHONOV


# ----------------------------------------------------------------------------- reference (previous algorithm)
def _ref_nodes(cams, node_uv, node_score):
    V = cams.num_views
    counts = [len(u) for u in node_uv]
    n, J = max(counts, default=0), node_uv[0].shape[1]
    uv = torch.zeros(V, n + 1, J, 2, dtype=torch.float64)
    w = torch.zeros(V, n + 1, J, dtype=torch.float64)
    for v in range(V):
        u, s = torch.as_tensor(node_uv[v], dtype=torch.float64), torch.as_tensor(node_score[v], dtype=torch.float64)
        ok = torch.isfinite(u).all(-1) & torch.isfinite(s)
        uv[v, :counts[v]] = torch.where(ok[..., None], u, torch.zeros_like(u))
        w[v, :counts[v]] = torch.where(ok, s.clamp(min=0), torch.zeros_like(s))
    return uv, w, cams.pixels_to_rays(uv), w.sum(-1) > 0, counts


def _mm_sq(cams, proj, obs, depth):
    """(V, ...) squared errors in mm of ``proj`` against ``obs`` (V, ..., 2) px at ``depth`` (V, ...) mm, each
    camera's u by depth / fx, v by depth / fy."""
    shape = (-1, *[1] * (depth.dim() - 1))
    z = depth.clamp(min=MIN_DEPTH_MM)
    du = (proj[..., 0] - obs[..., 0]) * z / cams.K[:, 0, 0].reshape(shape)
    dv = (proj[..., 1] - obs[..., 1]) * z / cams.K[:, 1, 1].reshape(shape)
    return du ** 2 + dv ** 2


def _ref_pairwise(cams, uv, w, rays, valid, threshold, metric_test):
    """compat, error: (V, V, n+1, n); row n (the dustbin) compatible with everything at error 0."""
    V, n = uv.shape[0], uv.shape[1] - 1
    compat = torch.zeros(V, V, n + 1, n, dtype=torch.bool)
    compat[:, :, n] = True
    error = torch.zeros(V, V, n + 1, n, dtype=torch.float64)
    C = cams.centers()
    for a in range(V):
        for b in range(a + 1, V):
            wa, wb = w[a, :n, None].expand(n, n, -1), w[b, None, :n].expand(n, n, -1)
            both = (wa > 0) & (wb > 0)
            wa, wb = wa * both, wb * both
            d = torch.stack([rays[a, :n, None].expand(n, n, -1, 3), rays[b, None, :n].expand(n, n, -1, 3)])
            X = triangulate_midpoint(torch.stack([C[a], C[b]])[:, None, :], d.reshape(2, -1, 3),
                                  torch.stack([wa, wb]).reshape(2, -1) + (~both).reshape(1, -1)).reshape(n, n, -1, 3)
            pa, da = cams.subset([a]).project(X)
            pb, db = cams.subset([b]).project(X)
            ea, eb = ((pa[0] - uv[a, :n, None]) ** 2).sum(-1), ((pb[0] - uv[b, None, :n]) ** 2).sum(-1)
            ma = _mm_sq(cams.subset([a]), pa, uv[a, None, :n, None].expand_as(pa), da)[0]
            mb = _mm_sq(cams.subset([b]), pb, uv[b, None, None, :n].expand_as(pb), db)[0]
            den = (wa + wb).sum(-1)
            err, err_mm = (torch.where(den > 0, num / den.clamp(min=1e-12), torch.zeros_like(num))
                           for num in ((wa * ea + wb * eb).sum(-1), (wa * ma + wb * mb).sum(-1)))
            error[a, b, :n] = err
            metric_ok = (err_mm <= metric_test[0]) | (err <= metric_test[1])
            compat[a, b, :n] = (err <= threshold) & metric_ok & valid[a, :n, None] & valid[b, None, :n]
    return compat, error


def _ref_grow(compat, error, valid, counts, max_edges, confident, dominant):
    """Exact growth (None when over max_edges) or the dominant growth, all partial tuples (P, V)."""
    V, n = compat.shape[0], compat.shape[-1]
    T = torch.cat([torch.full((1, 1), DUSTBIN), torch.nonzero(valid[0, :counts[0]])])
    err_sum = torch.zeros(T.shape[0], dtype=torch.float64)
    for v in range(1, V):
        idx = torch.where(T < 0, torch.full_like(T, n), T)
        ok = torch.ones(T.shape[0], n, dtype=torch.bool)
        added = torch.zeros(T.shape[0], n, dtype=torch.float64)
        for u in range(v):
            ok &= compat[u, v][idx[:, u]]
            added += error[u, v][idx[:, u]]
        ok, added = ok[:, :counts[v]], added[:, :counts[v]]
        if not dominant:
            if T.shape[0] + int(ok.sum()) > max_edges:
                return None
            p, j = torch.nonzero(ok, as_tuple=True)
            T = torch.cat([torch.cat([T, torch.full((T.shape[0], 1), DUSTBIN)], 1), torch.cat([T[p], j[:, None]], 1)])
            continue
        if counts[v] == 0:
            T = torch.cat([T, torch.full((T.shape[0], 1), DUSTBIN)], 1)
            continue
        n_real = (T >= 0).sum(1)
        cand = ok & (added / n_real.clamp(min=1)[:, None] <= confident)
        grown = (n_real >= 2) & cand.any(1)
        best = torch.where(cand, added, torch.full_like(added, float("inf"))).argmin(1)
        one = torch.nn.functional.one_hot(best, counts[v]).bool() & grown[:, None]
        ok = torch.where((n_real >= 2)[:, None], one, ok)
        p, j = torch.nonzero(ok, as_tuple=True)
        T = torch.cat([torch.cat([T[~grown], torch.full((int((~grown).sum()), 1), DUSTBIN)], 1),
                       torch.cat([T[p], j[:, None]], 1)])
        err_sum = torch.cat([err_sum[~grown], err_sum[p] + added[p, j]])
        if T.shape[0] > max_edges:
            n_real = (T >= 0).sum(1)
            pairs = (n_real * (n_real - 1) // 2).clamp(min=1)
            mean = torch.where(n_real <= 1, torch.full_like(err_sum, -1.0), err_sum / pairs)
            keep = torch.argsort(mean, stable=True)[:max_edges].sort().values
            T, err_sum = T[keep], err_sum[keep]
    return T


def _ref_full_test(cams, uv, w, rays, edges):
    V, n = uv.shape[0], uv.shape[1] - 1
    idx = torch.where(edges < 0, torch.full_like(edges, n), edges).T
    views = torch.arange(V)[:, None]
    ww = w[views, idx]
    joint_ok = (ww > 0).sum(0) >= 2
    d = rays[views, idx]
    A = (ww[..., None, None] * (torch.eye(3, dtype=torch.float64) - d[..., :, None] * d[..., None, :]))
    b = (A @ cams.centers()[:, None, None, :, None])[..., 0]
    X = torch.linalg.solve(A.sum(0) + MIDPOINT_TIKHONOV * torch.eye(3, dtype=torch.float64), b.sum(0)[..., None])[..., 0]
    X = torch.where(joint_ok[..., None], X, torch.zeros_like(X))
    proj, depth = cams.project(X)
    ww = torch.where((depth > MIN_DEPTH_MM) & joint_ok, ww, torch.zeros_like(ww))
    err, den = ((proj - uv[views, idx]) ** 2).sum(-1), ww.sum((0, 2))
    d, d_mm = (torch.where(den > 0, num / den, torch.full_like(num, float("inf")))
               for num in ((ww * err).sum((0, 2)), (ww * _mm_sq(cams, proj, uv[views, idx], depth)).sum((0, 2))))
    return d, X, (ww.sum(2) > 0).sum(0), d_mm


def _reference(cams, node_uv, node_score, cfg, dominant=False):
    """(multi-view edges (E, V) local ids in order, d_geom, points, m_eff, truncated) of the old builder
    (no ``max_exact_clique`` rule; ``dominant=True``: the dominant growth whatever the cap)."""
    uv, w, rays, valid, counts = _ref_nodes(cams, node_uv, node_score)
    compat, error = _ref_pairwise(cams, uv, w, rays, valid, cfg.pairwise_threshold(cams.num_views),
                                  cfg.pairwise_metric_test(cams.num_views))
    confident = cfg.dominant_scale * cfg.pixel_threshold
    dom = _ref_grow(compat, error, valid, counts, cfg.max_edges, confident, dominant=True)
    largest = int((dom >= 0).sum(1).max()) if dom.shape[0] else 0
    exact = not dominant and 2 ** largest <= cfg.max_edges
    T = _ref_grow(compat, error, valid, counts, cfg.max_edges, confident, False) if exact else None
    truncated = T is None and not dominant
    T = dom if T is None else T
    T = T[(T >= 0).sum(1) >= 2]
    d, X, m, d_mm = _ref_full_test(cams, uv, w, rays, T)
    keep = (d <= cfg.pixel_threshold) & ((d_mm <= cfg.metric_threshold) | (d <= cfg.metric_floor))
    return T[keep], d[keep], X[keep], m[keep], truncated


def _assert_matches_reference(hg, ref, V):
    edges, d, X, m, truncated = ref
    M = sum(hg.num_nodes)
    assert hg.truncated == truncated
    assert torch.equal(hg.edges[M:], edges)  # same edges, same order
    torch.testing.assert_close(hg.d_geom[M:], d, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(hg.points[M:], X, rtol=1e-9, atol=1e-7)
    torch.testing.assert_close(hg.cue[M:], geometric_cue(d, m, V), rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- tests
EXACT = [("ring", s, V, P, J) for s, (V, P, J) in enumerate([(2, 2, 1), (3, 3, 1), (4, 2, 3), (5, 4, 1), (5, 4, 15),
                                                               (6, 3, 2)])] \
    + [("dome", s, 5, 4, 1) for s in range(3)] + [("dome", 0, 7, 3, 1), ("dome", 1, 8, 2, 1)]


def _frame(kind, seed, V, P, J):
    if kind == "ring":
        return _scene(seed, V, P, J)
    cams, uv, sc, _ = bench_scene(V, P, seed)
    return cams, uv, sc


@pytest.mark.parametrize("mode", ["release", "scaled"])
@pytest.mark.parametrize("kind,seed,V,P,J", EXACT)
def test_exact_support_matches_reference(kind, seed, V, P, J, mode):
    cams, uv, w = _frame(kind, seed, V, P, J)
    cfg = HypergraphConfig(pairwise_mode=mode)
    hg = build_hypergraph(cams, uv, w, cfg)
    assert not hg.truncated
    _assert_matches_reference(hg, _reference(cams, uv, w, cfg), V)


TRUNCATED = [(12, 3, 1, 500), (10, 6, 0, 300), (20, 4, 0, 200_000), (5, 4, 0, 60), (8, 3, 2, 10)]


@pytest.mark.parametrize("mode", ["release", "scaled"])
@pytest.mark.parametrize("V,K,seed,max_edges", TRUNCATED)
def test_truncated_support_matches_reference(V, K, seed, max_edges, mode):
    """Dominant growth, including the cap that drops chains (and, at max_edges=10 < nodes, 1-node tuples)."""
    cams, uv, sc, _ = bench_scene(V, K, seed)
    cfg = HypergraphConfig(pairwise_mode=mode, max_edges=max_edges, max_exact_clique=0)
    with pytest.warns(UserWarning, match="max_edges"):
        hg = build_hypergraph(cams, uv, sc, cfg)
    _assert_matches_reference(hg, _reference(cams, uv, sc, cfg), V)
    assert hg.truncated


def test_batched_equals_one_by_one():
    """Frames of different sizes (one capped, one empty, one with an empty view) built together."""
    cams = bench_scene(6, 1, 0)[0]
    frames = [bench_scene(6, k, s)[1:3] for s, k in enumerate([4, 2, 7, 1, 3])]
    uv, sc = [list(f[0]) for f in frames], [list(f[1]) for f in frames]
    uv.append([torch.zeros(0, 1, 2, dtype=torch.float64)] * 6)
    sc.append([torch.zeros(0, 1, dtype=torch.float64)] * 6)
    uv[1][2], sc[1][2] = uv[1][2][:0], sc[1][2][:0]
    cfg = HypergraphConfig(pairwise_mode="scaled", max_edges=400)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = [build_hypergraph(cams, u, s, cfg) for u, s in zip(uv, sc)]
        many = build_hypergraphs(cams, uv, sc, cfg)
    assert any(h.truncated for h in one) and not all(h.truncated for h in one)
    assert len(many) == len(one)
    for a, b in zip(many, one):
        assert a.num_nodes == b.num_nodes and a.truncated == b.truncated
        for name in ("edges", "node_view", "num_real"):
            assert torch.equal(getattr(a, name), getattr(b, name))
        for name in ("cue", "d_geom", "points", "node_uv", "node_score"):
            torch.testing.assert_close(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-9)


def test_batched_warning_names_frames():
    cams, uv, sc, _ = bench_scene(10, 4, 0)
    _, uv2, sc2, _ = bench_scene(10, 1, 1)
    with pytest.warns(UserWarning, match=r"frames \[0\]"):
        build_hypergraphs(cams, [uv, uv2], [sc, sc2], HypergraphConfig(max_edges=2000, max_exact_clique=0))


def _tables(seed, V, P, mode="release"):
    cams, uv, w = _scene(seed, V, P, 1, outliers=2)
    nodes = H._prepare_nodes(cams, [uv], [w])
    pw = H.pairwise_compatibility(cams, nodes, HypergraphConfig(pairwise_mode=mode).pairwise_threshold(V))
    return growth.compat_tables(nodes.layout, pw.a, pw.b, pw.error, pw.compat), nodes.layout


@pytest.mark.parametrize("seed", range(4))
def test_tuple_order_is_the_growth_order(seed):
    tables, layout = _tables(seed, 5, 3)
    T, _, failed = growth.grow_exact(tables, layout, np.array([0]), 10 ** 9)
    assert not failed.any()
    local = np.where(T >= 0, T - layout.offsets[0], DUSTBIN)
    shuffled = np.random.default_rng(seed).permutation(T.shape[0])
    assert np.array_equal(local[shuffled][growth.tuple_order(local[shuffled])], local)


@pytest.mark.parametrize("seed", range(4))
def test_greedy_clique_is_a_lower_bound(seed):
    """Each frame's greedy clique of m nodes implies >= 2^m partial tuples in the exact growth."""
    tables, layout = _tables(seed, 6, 3, mode="scaled")
    m = int(growth.greedy_clique_sizes(tables, layout)[0])
    T, _, _ = growth.grow_exact(tables, layout, np.array([0]), 10 ** 9)
    assert 2 <= m <= int((T >= 0).sum(1).max())  # a clique of m nodes is a consistent tuple with m nodes
    assert T.shape[0] >= 2 ** m


def test_exact_growth_drops_only_frames_over_the_cap():
    tables, layout = _tables(0, 5, 3)
    T, _, _ = growth.grow_exact(tables, layout, np.array([0]), 10 ** 9)
    n = T.shape[0]
    T2, tf, failed = growth.grow_exact(tables, layout, np.array([0]), n)
    assert not failed.any() and np.array_equal(T2, T) and (tf == 0).all()
    T3, _, failed = growth.grow_exact(tables, layout, np.array([0]), n - 1)
    assert failed[0] and T3.shape[0] == 0


@pytest.mark.parametrize("V,K,seed", [(10, 3, 0), (12, 4, 1), (9, 2, 2)])
def test_frames_with_more_cameras_than_max_exact_clique_grow_dominantly(V, K, seed):
    """Someone seen by more than ``max_exact_clique`` cameras: the dominant growth, without cap or warning."""
    cams, uv, sc, person = bench_scene(V, K, seed)
    cfg = HypergraphConfig(pairwise_mode="scaled")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hg = build_hypergraph(cams, uv, sc, cfg)
    assert hg.dominant and not hg.truncated
    _assert_matches_reference(hg, _reference(cams, uv, sc, cfg, dominant=True), V)
    assert full_edges_found(hg, person, K) == K
    exact = build_hypergraph(cams, uv, sc, replace(cfg, max_exact_clique=0, max_edges=10 ** 7))
    assert not exact.dominant and not exact.truncated and exact.num_edges > 4 * hg.num_edges
    assert set(map(tuple, hg.edges.tolist())) <= set(map(tuple, exact.edges.tolist()))


@pytest.mark.parametrize("size,dominant", [(8, False), (9, True)])
def test_max_exact_clique_boundary(monkeypatch, size, dominant):
    """A frame whose compatible set has exactly max_exact_clique nodes grows exactly, one more dominantly."""
    cams, uv, sc, _ = bench_scene(10, 2, 0)
    monkeypatch.setattr(growth, "greedy_clique_sizes", lambda tables, layout: np.array([size]))
    hg = build_hypergraph(cams, uv, sc, HypergraphConfig(max_exact_clique=8))
    assert hg.dominant == dominant and not hg.truncated
    exact = build_hypergraph(cams, uv, sc, HypergraphConfig(max_exact_clique=0))
    assert torch.equal(hg.edges, exact.edges) != dominant


@pytest.mark.parametrize("V,K,seed", [(5, 4, 0), (8, 3, 1)])
def test_max_exact_clique_changes_nothing_up_to_its_size(V, K, seed):
    cams, uv, sc, _ = bench_scene(V, K, seed)
    hg = build_hypergraph(cams, uv, sc, HypergraphConfig(max_exact_clique=V))
    assert not hg.dominant
    off = build_hypergraph(cams, uv, sc, HypergraphConfig(max_exact_clique=0))
    assert torch.equal(hg.edges, off.edges)
    low = build_hypergraph(cams, uv, sc, HypergraphConfig(max_exact_clique=V - 1))  # everyone is seen by all V
    assert low.dominant and low.num_edges < off.num_edges
