"""Tests of the COMPOSE-style exact-cover association solver."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from dispose.assignment.types import DUSTBIN
from dispose.data.frames import ViewDetections
from dispose.errors import DisposeInputError
from dispose.geometry import triangulate
from dispose.solvers.compose import (ComposeConfig, compose_frame, greedy_packing, packing_gains, solve_compose,
                                     solve_packing)

# Panoptic-15 template in mm around the mid-hip, facing +y, z up
TEMPLATE = np.array([[0, 0, 500], [0, 60, 650], [0, 0, 0], [180, 0, 470], [200, 0, 200], [210, 0, -30],
                     [100, 0, 0], [110, 0, -450], [110, 0, -880], [-180, 0, 470], [-200, 0, 200],
                     [-210, 0, -30], [-100, 0, 0], [-110, 0, -450], [-110, 0, -880]], dtype=np.float64)


def _skeletons(rng, num_people, min_gap_mm=600.0):
    roots = []
    while len(roots) < num_people:
        r = rng.uniform(-1000, 1000, size=2)
        if all(np.linalg.norm(r - q) > min_gap_mm for q in roots):
            roots.append(r)
    out = []
    for r in roots:
        a = rng.uniform(0, 2 * np.pi)
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(TEMPLATE @ R.T + np.array([r[0], r[1], 950.0]) + rng.normal(0, 20, TEMPLATE.shape))
    return np.stack(out)  # (P, 15, 3)


def _detect(cams, skel, rng, noise_px=2.0, seen=None):
    """Per view: shuffled detections (N_v, 15, 3) and the person of each; joints outside the image get score 0."""
    uv, depth = cams.project(torch.as_tensor(skel))
    inside = cams.inside_image(uv) & (depth > 0)
    uv, inside = uv.numpy(), inside.numpy()
    views, owners = [], []
    for v in range(cams.num_views):
        people = [p for p in range(skel.shape[0]) if (seen is None or seen[p, v]) and inside[v, p].sum() >= 8]
        people = list(rng.permutation(people))
        dets = []
        for p in people:
            xy = uv[v, p] + rng.normal(0, noise_px, (15, 2))
            sc = np.where(inside[v, p], rng.uniform(0.6, 1.0, 15), 0.0)
            dets.append(np.concatenate([xy, sc[:, None]], 1))
        views.append(ViewDetections(poses=np.array(dets).reshape(-1, 15, 3)))
        owners.append(people)
    return tuple(views), owners


def _truth(owners, num_people, V):
    t = np.full((num_people, V), DUSTBIN)
    for v, ps in enumerate(owners):
        for i, p in enumerate(ps):
            t[p, v] = i
    return {tuple(row) for row in t if (row >= 0).sum() >= 2}


# ----------------------------------------------------------------------------- packing
def test_gain_formula():
    class HG:  # the fields packing_gains reads
        num_real = torch.tensor([1, 2, 3, 2])
        cue = torch.tensor([0.3, 0.5, 0.9, 0.39], dtype=torch.float64)
    g = packing_gains(HG, ComposeConfig())
    assert g[0] == -float("inf") and g[3] == -float("inf")  # singleton, below hedge_conf_thresh
    assert float(g[1]) == pytest.approx(2 * (0.5 - 1.0 + 2.5) - 2.5)
    assert float(g[2]) == pytest.approx(3 * (0.9 + 1.5) - 2.5)


def test_milp_beats_greedy():
    edges = torch.tensor([[0, 2, 4], [0, 3, DUSTBIN], [1, 2, DUSTBIN]])
    gains = torch.tensor([5.0, 3.0, 3.0], dtype=torch.float64)
    assert greedy_packing(edges, gains, 5).tolist() == [0]
    chosen, method = solve_packing(edges, gains, 5)
    assert method == "milp" and chosen.tolist() == [1, 2]
    chosen, method = solve_packing(edges, gains, 5, ComposeConfig(force_greedy=True))
    assert method == "greedy" and chosen.tolist() == [0]


@pytest.mark.parametrize("seed", range(6))
def test_milp_matches_exhaustive_search(seed):
    g = torch.Generator().manual_seed(seed)
    E, V, M = 11, 3, 7
    edges = torch.randint(-1, M, (E, V), generator=g)
    gains = torch.rand(E, generator=g, dtype=torch.float64) * 4 - 0.5
    chosen, _ = solve_packing(edges, gains, M)
    best = 0.0
    for r in range(1, E + 1):
        for sub in itertools.combinations(range(E), r):
            ids = edges[list(sub)]
            ids = ids[ids >= 0]
            if ids.unique().numel() == ids.numel():
                best = max(best, float(gains[list(sub)].clamp(min=0).sum()))
    ids = edges[chosen][edges[chosen] >= 0]
    assert ids.unique().numel() == ids.numel()
    assert float(gains[chosen].sum()) == pytest.approx(best)


def test_greedy_fallback_warns():
    edges = torch.tensor([[0, 2, 4], [0, 3, DUSTBIN], [1, 2, DUSTBIN]])
    gains = torch.tensor([5.0, 3.0, 3.0], dtype=torch.float64)
    with pytest.warns(UserWarning, match="max_milp_edges"):
        chosen, method = solve_packing(edges, gains, 5, ComposeConfig(max_milp_edges=2))
    assert method == "greedy" and chosen.tolist() == [0]


# ----------------------------------------------------------------------------- frames
def test_five_views_four_people(ring_cameras):
    rng = np.random.default_rng(0)
    skel = _skeletons(rng, 4)
    views, owners = _detect(ring_cameras, skel, rng)
    res = compose_frame(ring_cameras, views)
    a = res.association
    assert a.method == "compose-milp" and a.num_people == 4
    assert {tuple(r) for r in a.edges.tolist()} == _truth(owners, 4, 5)
    assert res.singles.shape == (0, 2) and not res.truncated
    assert bool((res.cues >= 0.4).all()) and bool((a.scores[:-1] >= a.scores[1:]).all())
    # the association triangulates to the right people
    for p, row in enumerate(a.edges.tolist()):
        obs = np.stack([views[v].poses[i] if i >= 0 else np.zeros((15, 3)) for v, i in enumerate(row)])
        tri = triangulate(ring_cameras, torch.as_tensor(obs[..., :2]), torch.as_tensor(obs[..., 2]))
        person = owners[next(v for v, i in enumerate(row) if i >= 0)][row[next(v for v, i in enumerate(row)
                                                                            if i >= 0)]]
        err = np.linalg.norm(tri.points.numpy() - skel[person], axis=-1)[tri.valid.numpy()]
        assert err.mean() < 30.0


def test_duplicates_and_single_view_person(ring_cameras):
    rng = np.random.default_rng(1)
    skel = _skeletons(rng, 3)
    seen = np.ones((3, 5), dtype=bool)
    seen[2] = [False, False, True, False, False]  # person 2 only in view 2
    views, owners = _detect(ring_cameras, skel, rng, seen=seen)
    dup = views[0].poses[0].copy()
    dup[:, :2] += rng.normal(0, 1.0, (15, 2))
    views = (ViewDetections(poses=np.concatenate([views[0].poses, dup[None]])),) + views[1:]
    res = compose_frame(ring_cameras, views)
    a = res.association
    assert a.num_people == 2
    got = {tuple(r) for r in a.edges.tolist()}
    truth = _truth(owners, 3, 5)
    dup_idx = views[0].poses.shape[0] - 1
    alt = {tuple(dup_idx if (v == 0 and i == 0) else i for v, i in enumerate(t)) for t in truth}
    assert all(t in truth or t in alt for t in got) and len(got) == 2
    left = {tuple(s) for s in res.singles.tolist()}
    lone = (2, owners[2].index(2))
    assert lone in left and ((0, 0) in left) != ((0, dup_idx) in left) and len(left) == 2


def test_low_root_confidence_is_ignored(ring_cameras):
    rng = np.random.default_rng(2)
    views, owners = _detect(ring_cameras, _skeletons(rng, 2), rng)
    poses = views[1].poses.copy()
    poses[0, 2, 2] = 0.1  # root score below root_min_conf
    views = views[:1] + (ViewDetections(poses=poses),) + views[2:]
    res = compose_frame(ring_cameras, views)
    assert not bool((res.association.edges[:, 1] == 0).any())
    assert (1, 0) not in {tuple(s) for s in res.singles.tolist()}
    assert res.association.num_people == 2


def test_one_view_and_empty_frames(ring_cameras):
    rng = np.random.default_rng(3)
    one = ring_cameras.subset([0])
    views, _ = _detect(one, _skeletons(rng, 2), rng)
    res = compose_frame(one, views)
    assert res.association.num_people == 0 and res.association.edges.shape == (0, 1)
    assert res.singles.tolist() == [[0, 0], [0, 1]]
    empty = tuple(ViewDetections.empty() for _ in range(5))
    a = solve_compose(ring_cameras, empty)
    assert a.num_people == 0 and a.edges.shape == (0, 5) and a.scores.shape == (0,)


def test_bad_input(ring_cameras):
    with pytest.raises(DisposeInputError, match="views"):
        solve_compose(ring_cameras, (ViewDetections.empty(),) * 4)
    with pytest.raises(DisposeInputError, match="poses"):
        solve_compose(ring_cameras, (ViewDetections(poses=np.zeros((2, 15))),) + (ViewDetections.empty(),) * 4)


def test_people_with_one_hip_in_every_view_are_still_associated():
    """COCO detections lose the (derived) mid-hip with either hip; COMPOSE still uses them through the
    single-hip root estimate (the release ignores such detections)."""
    from dataclasses import replace

    from dispose.data.skeletons import PANOPTIC15
    from dispose.data.synthetic import SceneConfig, generate_frames
    frame = generate_frames(SceneConfig(num_people=(3, 3), num_views=4, seed=11), 1)[0]
    views = []
    for v in frame.views:
        p = np.asarray(v.poses).copy()
        p[:, PANOPTIC15.root] = 0.0
        p[::2, PANOPTIC15.index("l_hip")] = 0.0  # alternate sides
        p[1::2, PANOPTIC15.index("r_hip")] = 0.0
        views.append(replace(v, poses=p))
    views = tuple(views)
    full = compose_frame(frame.cameras, frame.views).association.edges
    one_hip = compose_frame(frame.cameras, views).association.edges
    release = compose_frame(frame.cameras, views, ComposeConfig(single_hip_fallback=False)).association.edges
    multi = lambda e: int(((e >= 0).sum(1) >= 2).sum())
    assert multi(one_hip) == multi(full) == 3
    assert multi(release) == 0
