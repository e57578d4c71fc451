"""Tests of the pruned hypergraph builder against a brute-force Cartesian-product reference."""
from __future__ import annotations

import itertools
import math
import warnings

import pytest
import torch

from dispose.assignment import hypergraph as H
from dispose.assignment import hypergraph_growth
from dispose.assignment.cues import geometric_cue
from dispose.assignment.hypergraph import (
    HypergraphConfig,
    build_hypergraph,
)
from dispose.assignment.hypergraph_bench import (
    bench_hypergraph,
    bench_scene,
    full_edges_found,
)
from dispose.assignment.types import DUSTBIN
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate_midpoint
from ring_rigs import ring_cams


# ----------------------------------------------------------------------------- brute-force reference
def _mm_sq(sub, proj, obs, depth):
    """(n, J) squared errors in mm of ``proj`` against ``obs`` (n, J, 2) px in the cameras ``sub`` (n views) at
    ``depth`` (n, J) mm: u by depth / fx, v by depth / fy."""
    z = depth.clamp(min=1e-3)
    du = (proj[..., 0] - obs[..., 0]) * z / sub.K[:, 0, 0, None]
    dv = (proj[..., 1] - obs[..., 1]) * z / sub.K[:, 1, 1, None]
    return du ** 2 + dv ** 2


def _pair_error_ref(cams, uv, w, a, i, b, j):
    """Loop reference of the 2-view pre-filter errors (px^2, mm^2); 0 when no joint is shared."""
    sub = cams.subset([a, b])
    obs = torch.stack([uv[a][i], uv[b][j]])  # (2, J, 2)
    ww = torch.stack([w[a][i], w[b][j]])  # (2, J)
    both = (ww > 0).all(0)
    if not bool(both.any()):
        return 0.0, 0.0
    ww = ww * both
    X = triangulate_midpoint(sub.centers(), sub.pixels_to_rays(obs), ww + (~both))
    proj, depth = sub.project(X)
    err = ((proj - obs) ** 2).sum(-1)
    return float((ww * err).sum() / ww.sum()), float((ww * _mm_sq(sub, proj, obs, depth)).sum() / ww.sum())


def _full_ref(cams, uv, w, tup):
    """Loop reference of the full test: (d_geom px^2, points (J, 3), m_eff, d_metric mm^2)."""
    views = [v for v, n in enumerate(tup) if n >= 0]
    sub = cams.subset(views)
    obs = torch.stack([uv[v][tup[v]] for v in views])
    ww = torch.stack([w[v][tup[v]] for v in views])
    ok = (ww > 0).sum(0) >= 2
    ww = ww * ok
    X = triangulate_midpoint(sub.centers(), sub.pixels_to_rays(obs), ww)
    X = torch.where(ok[:, None], X, torch.zeros_like(X))
    proj, depth = sub.project(X)
    w_eff = ww * (depth > 1e-3)
    err = ((proj - obs) ** 2).sum(-1)
    den = float(w_eff.sum())
    d = float((w_eff * err).sum()) / den if den > 0 else math.inf
    d_mm = float((w_eff * _mm_sq(sub, proj, obs, depth)).sum()) / den if den > 0 else math.inf
    return d, X, int((w_eff.sum(1) > 0).sum()), d_mm


def brute_force(cams, uv, w, cfg, prefilter=True):
    """Every tuple of the Cartesian product with >= 2 valid real nodes passing the tests: {tuple: (d, X, m)}."""
    V = cams.num_views
    thr, (thr_mm, floor) = cfg.pairwise_threshold(V), cfg.pairwise_metric_test(V)
    cache = {}

    def pair_ok(a, i, b, j):
        if (a, i, b, j) not in cache:
            e, e_mm = _pair_error_ref(cams, uv, w, a, i, b, j)
            cache[a, i, b, j] = e <= thr and (e_mm <= thr_mm or e <= floor)
        return cache[a, i, b, j]

    choices = [[DUSTBIN] + [i for i in range(len(uv[v])) if float(w[v][i].sum()) > 0] for v in range(V)]
    out = {}
    for tup in itertools.product(*choices):
        real = [(v, n) for v, n in enumerate(tup) if n >= 0]
        if len(real) < 2:
            continue
        if prefilter and not all(pair_ok(a, i, b, j) for (a, i), (b, j) in itertools.combinations(real, 2)):
            continue
        d, X, m, d_mm = _full_ref(cams, uv, w, tup)
        if d <= cfg.pixel_threshold and (d_mm <= cfg.metric_threshold or d <= cfg.metric_floor):
            out[tup] = (d, X, m)
    return out


def _multi(hg):
    M = sum(hg.num_nodes)
    return {tuple(e.tolist()): k for k, e in enumerate(hg.edges[M:], start=M)}


# ----------------------------------------------------------------------------- scenes
def _distorted_ring(V):
    base = ring_cams(V, phase=0.3)
    dist = torch.tensor([[-0.2, 0.05, 1e-3, -1e-3, 0.0]]).expand(V, 5)
    return Cameras.create(base.K, base.R, base.t, dist, base.image_size)


def _scene(seed, V, persons, J, noise_px=3.0, outliers=1):
    """Random people (J joints) seen by V distorted cameras, shuffled nodes, one outlier per view, some zero scores."""
    g = torch.Generator().manual_seed(seed)
    cams = _distorted_ring(V)
    centre = torch.rand(persons, 1, 3, generator=g, dtype=torch.float64) * torch.tensor([1600.0, 1600.0, 0.0]) \
        - torch.tensor([800.0, 800.0, -1000.0])
    pts = centre + 150 * torch.randn(persons, J, 3, generator=g, dtype=torch.float64)
    proj, _ = cams.project(pts)  # (V, P, J, 2)
    uv, w = [], []
    for v in range(V):
        keep = torch.rand(persons, generator=g) < 0.85
        u = proj[v, keep] + noise_px * torch.randn(int(keep.sum()), J, 2, generator=g, dtype=torch.float64)
        u = torch.cat([u, torch.rand(outliers, J, 2, generator=g, dtype=torch.float64) * 800])
        s = 0.3 + 0.7 * torch.rand(u.shape[0], J, generator=g, dtype=torch.float64)
        s = torch.where(torch.rand(s.shape, generator=g) < 0.15, torch.zeros_like(s), s)
        perm = torch.randperm(u.shape[0], generator=g)
        uv.append(u[perm])
        w.append(s[perm])
    return cams, uv, w


SMALL = [(seed, V, P, J) for seed, (V, P, J) in enumerate([(2, 2, 1), (3, 2, 1), (3, 2, 3), (4, 2, 1), (4, 1, 2),
                                                           (3, 3, 1), (4, 2, 3)])]


@pytest.mark.parametrize("mode", ["release", "scaled"])
@pytest.mark.parametrize("seed,V,P,J", SMALL)
def test_matches_brute_force(seed, V, P, J, mode):
    cams, uv, w = _scene(seed, V, P, J)
    cfg = HypergraphConfig(pairwise_mode=mode)
    hg = build_hypergraph(cams, uv, w, cfg)
    ref = brute_force(cams, uv, w, cfg)
    got = _multi(hg)
    assert set(got) == set(ref)
    for tup, (d, X, m) in ref.items():
        k = got[tup]
        assert float(hg.d_geom[k]) == pytest.approx(d, rel=1e-6, abs=1e-6)
        torch.testing.assert_close(hg.points[k], X, rtol=1e-6, atol=1e-4)
        z = geometric_cue(torch.tensor([d]), torch.tensor([m]), V)
        assert float(hg.cue[k]) == pytest.approx(float(z), rel=1e-6)
    assert not hg.truncated


@pytest.mark.parametrize("mode", ["release", "scaled"])
@pytest.mark.parametrize("seed,V,P,J", SMALL)
def test_prefilter_is_safe(seed, V, P, J, mode):
    """On these scenes neither pre-filter loses an edge that passes the full test."""
    cams, uv, w = _scene(seed, V, P, J)
    cfg = HypergraphConfig(pairwise_mode=mode)
    assert set(_multi(build_hypergraph(cams, uv, w, cfg))) == set(brute_force(cams, uv, w, cfg, prefilter=False))


def test_scaled_prefilter_prunes_more_than_release():
    cams, uv, w = _scene(3, 4, 3, 1, outliers=2)
    nodes = H._prepare_nodes(cams, [uv], [w])
    loose = H.pairwise_compatibility(cams, nodes, HypergraphConfig().pairwise_threshold(4)).compat
    tight = H.pairwise_compatibility(cams, nodes,
                                     HypergraphConfig(pairwise_mode="scaled").pairwise_threshold(4)).compat
    assert bool((tight <= loose).all()) and int(tight.sum()) < int(loose.sum())


def test_structure_singletons_and_cues(ring_cameras):
    cams, uv, w = _scene(5, 4, 2, 1)
    hg = build_hypergraph(cams, uv, w)
    M = sum(hg.num_nodes)
    assert hg.num_nodes == tuple(len(u) for u in uv)
    assert hg.node_uv.shape == (M, 1, 2) and hg.node_score.shape == (M, 1)
    g = hg.global_edges()
    torch.testing.assert_close(g[torch.arange(M), hg.node_view], torch.arange(M))  # edge i = singleton of node i
    assert bool((hg.num_real[:M] == 1).all()) and bool((hg.num_real[M:] >= 2).all())
    torch.testing.assert_close(hg.cue[:M], torch.full((M,), 0.3, dtype=hg.cue.dtype))
    assert bool((hg.d_geom[:M] == 0).all()) and bool((hg.points[:M] == 0).all())
    assert bool((hg.d_geom[M:] <= 4096).all())
    torch.testing.assert_close(hg.num_real, (hg.edges >= 0).sum(1))
    torch.testing.assert_close(torch.cat([u for u in uv]), hg.node_uv)
    assert len(set(map(tuple, hg.edges.tolist()))) == hg.num_edges  # no duplicates


def test_zero_score_node_only_singleton():
    cams, uv, w = _scene(1, 3, 2, 1, outliers=0)
    w[1] = w[1].clone()
    w[1][0] = 0.0
    uv[1] = uv[1].clone()
    uv[1][0] = float("nan")
    hg = build_hypergraph(cams, uv, w)
    has = (hg.edges[:, 1] == 0) & (hg.num_real >= 2)
    assert not bool(has.any())
    assert int(((hg.edges[:, 1] == 0) & (hg.num_real == 1)).sum()) == 1
    assert bool(torch.isfinite(hg.node_uv).all())


def test_bitmask_and_bool_growth_agree(monkeypatch):
    cams, uv, w = _scene(2, 4, 3, 1, outliers=2)
    cfg = HypergraphConfig()
    fast = build_hypergraph(cams, uv, w, cfg)
    monkeypatch.setattr(hypergraph_growth, "MAX_BITMASK_NODES", 0)
    slow = build_hypergraph(cams, uv, w, cfg)
    assert torch.equal(fast.edges, slow.edges)


def _field_scene(seed, V, persons, noise_px=1.5, distance_mm=25000.0, fy_over_fx=1.0):
    """Roots (J = 1) of people 2.5 m apart on a 20 x 10 m field seen by V cameras ~``distance_mm`` away (focal
    1000 px): (cams, uv, w, person of each node per view); every person in every view, nodes shuffled."""
    g = torch.Generator().manual_seed(seed)
    ang = torch.arange(V, dtype=torch.float64) * (2 * math.pi / V) + 0.2
    eye = torch.stack([distance_mm * ang.cos(), 0.6 * distance_mm * ang.sin(), torch.full_like(ang, 8000.0)], -1)
    cams = Cameras.from_lookat(eye, torch.zeros(V, 3, dtype=torch.float64), 1000.0, (1920, 1080))
    K = cams.K.clone()
    K[:, 1, 1] *= fy_over_fx
    cams = Cameras.create(K, cams.R, cams.t, cams.dist, cams.image_size)
    grid = torch.tensor([(x, y) for x in range(-4, 5) for y in range(-2, 3)], dtype=torch.float64) * 2500.0
    pick = grid[torch.randperm(grid.shape[0], generator=g)[:persons]]
    roots = torch.cat([pick, torch.full((persons, 1), 900.0, dtype=torch.float64)], 1)[:, None]  # (P, 1, 3)
    proj, _ = cams.project(roots)
    uv, w, who = [], [], []
    for v in range(V):
        perm = torch.randperm(persons, generator=g)
        uv.append(proj[v, perm] + noise_px * torch.randn(persons, 1, 2, generator=g, dtype=torch.float64))
        w.append(torch.ones(persons, 1, dtype=torch.float64))
        who.append(perm)
    return cams, uv, w, who


def _mixes_people(hg, who):
    """(E,) True for edges whose real members are detections of more than one person."""
    person = torch.stack([torch.where(e >= 0, who[v][e.clamp(min=0)], torch.full_like(e, -1))
                          for v, e in enumerate(hg.edges.T)], 1)
    lo = torch.where(person >= 0, person, torch.full_like(person, 10 ** 6)).min(1).values
    return ((person >= 0) & (person != lo[:, None])).any(1)


@pytest.mark.parametrize("fy_over_fx", [1.0, 0.6])
def test_metric_test_matches_brute_force_where_it_binds(fy_over_fx):
    """Far cameras: the mm test removes tuples the pixel test keeps; builder and loop reference agree (also
    with non-square pixels: u in mm by fx, v by fy)."""
    cams, uv, w, _ = _field_scene(0, 3, 6, fy_over_fx=fy_over_fx)
    cfg, pixels_only = HypergraphConfig(pairwise_mode="scaled"), HypergraphConfig(pairwise_mode="scaled",
                                                                                   metric_threshold=math.inf)
    ref = brute_force(cams, uv, w, cfg)
    assert set(_multi(build_hypergraph(cams, uv, w, cfg))) == set(ref)
    assert set(ref) < set(brute_force(cams, uv, w, pixels_only))


def test_metric_test_prunes_only_mixed_people_on_a_far_field():
    """25 m away a 32 px RMS error is ~0.8 m: the mm test removes wrong pairings, keeps every true one."""
    cams, uv, w, who = _field_scene(1, 6, 12)
    hg = build_hypergraph(cams, uv, w, HypergraphConfig(pairwise_mode="scaled"))
    loose = build_hypergraph(cams, uv, w, HypergraphConfig(pairwise_mode="scaled", metric_threshold=math.inf))
    kept, all_loose = set(map(tuple, hg.edges.tolist())), set(map(tuple, loose.edges.tolist()))
    assert kept < all_loose
    removed = torch.tensor([e not in kept for e in map(tuple, loose.edges.tolist())])
    assert bool(_mixes_people(loose, who)[removed].all())
    assert int(_mixes_people(loose, who).sum()) > 2 * int(_mixes_people(hg, who).sum())
    assert _full_tuples(who, 12) <= kept  # each person's all-view tuple survives


def _full_tuples(who, persons):
    return {tuple(int((who[v] == p).nonzero()) for v in range(len(who))) for p in range(persons)}


def test_metric_floor_keeps_true_matches_of_very_far_cameras():
    """80 m away 1.5 px of noise is ~120 mm, beyond the mm test: the pixel floor keeps every true tuple."""
    cams, uv, w, who = _field_scene(2, 4, 8, distance_mm=80000.0)
    kept = set(map(tuple, build_hypergraph(cams, uv, w, HypergraphConfig(pairwise_mode="scaled")).edges.tolist()))
    assert _full_tuples(who, 8) <= kept
    no_floor = build_hypergraph(cams, uv, w, HypergraphConfig(pairwise_mode="scaled", metric_floor=0.0))
    assert not _full_tuples(who, 8) <= set(map(tuple, no_floor.edges.tolist()))


def test_truncation_warns_and_keeps_full_edges():
    cams, uv, sc, person = bench_scene(12, 3, seed=1)
    cfg = HypergraphConfig(pairwise_mode="scaled", max_edges=500, max_exact_clique=0)
    with pytest.warns(UserWarning, match="max_edges"):
        hg = build_hypergraph(cams, uv, sc, cfg)
    assert hg.truncated and hg.dominant
    assert full_edges_found(hg, person, 3) == 3
    exact = build_hypergraph(cams, uv, sc, HypergraphConfig(pairwise_mode="scaled", max_exact_clique=0))
    assert not exact.truncated and exact.num_edges > hg.num_edges
    assert set(map(tuple, hg.edges.tolist())) <= set(map(tuple, exact.edges.tolist()))


@pytest.mark.parametrize("mode", ["release", "scaled"])
def test_large_rig_is_truncated_but_finds_everyone(mode):
    cams, uv, sc, person = bench_scene(24, 4, seed=0)
    with pytest.warns(UserWarning):
        hg = build_hypergraph(cams, uv, sc, HypergraphConfig(pairwise_mode=mode, max_edges=20_000, max_exact_clique=0))
    assert hg.truncated and full_edges_found(hg, person, 4) == 4
    assert hg.num_edges < 20_000 + sum(hg.num_nodes)
    with warnings.catch_warnings():  # by default a rig this large grows dominantly by design: no cap, no warning
        warnings.simplefilter("error")
        dom = build_hypergraph(cams, uv, sc, HypergraphConfig(pairwise_mode=mode, max_edges=20_000))
    assert dom.dominant and not dom.truncated and torch.equal(dom.edges, hg.edges)


def test_empty_and_single_view(ring_cameras):
    empty = [torch.zeros(0, 1, 2)] * 5
    hg = build_hypergraph(ring_cameras, empty, [torch.zeros(0, 1)] * 5)
    assert hg.num_edges == 0 and hg.edges.shape == (0, 5) and hg.points.shape == (0, 1, 3)
    one = ring_cameras.subset([0])
    hg = build_hypergraph(one, [torch.tensor([[[10.0, 20.0]], [[30.0, 40.0]]])], [torch.ones(2, 1)])
    assert hg.num_edges == 2 and bool((hg.num_real == 1).all())


def test_bad_input(ring_cameras):
    uv = [torch.zeros(2, 1, 2)] * 5
    with pytest.raises(DisposeInputError, match="node_uv"):
        build_hypergraph(ring_cameras, uv[:4], [torch.ones(2, 1)] * 4)
    with pytest.raises(DisposeInputError):
        build_hypergraph(ring_cameras, uv[:4] + [torch.zeros(2, 3, 2)], [torch.ones(2, 1)] * 4 + [torch.ones(2, 3)])
    with pytest.raises(DisposeInputError, match="pairwise_mode"):
        build_hypergraph(ring_cameras, uv, [torch.ones(2, 1)] * 5, HypergraphConfig(pairwise_mode="tight"))


def test_bench_rows():
    rows = bench_hypergraph(views=(3,), people=(2,), repeats=1)
    assert len(rows) == 1 and rows[0]["views"] == 3 and rows[0]["full_edges_found"] == 2
    assert rows[0]["edges"] >= rows[0]["nodes"] > 0 and rows[0]["best_ms"] > 0
