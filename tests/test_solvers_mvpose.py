"""Tests of the MvPose-style association solver (dispose.solvers.mvpose)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from dispose.data.frames import ViewDetections
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.solvers.mvpose import (MvPoseConfig, _stack_detections, decode_clusters, epipolar_distances,
                                    fundamental_matrices, geometric_affinity, match_svt, project_capped_simplex,
                                    solve_mvpose)
from solvers_scene import association_to_ids, make_views, random_people


def _perfect(ids: list[tuple[int, ...]], num_people: int, views_per_person: dict[int, int] | None = None) -> bool:
    """Every row is one ground-truth person, every person appears once, with the expected view count."""
    people = []
    for row in ids:
        real = {x for x in row if x >= 0}
        if len(real) != 1:
            return False
        people.append(real.pop())
        expected = (views_per_person or {}).get(people[-1])
        if expected is not None and sum(x >= 0 for x in row) != expected:
            return False
    return sorted(people) == list(range(num_people))


def _distorted_rig(ring_cameras: Cameras) -> Cameras:
    dist = torch.tensor([[-0.2, 0.05, 1e-3, -1e-3, 0.0]] * 5, dtype=torch.float64)
    c = ring_cameras
    return Cameras.create(c.K, c.R, c.t, dist, c.image_size)


# --------------------------------------------------------------------------- affinity
def test_fundamental_matrix_matches_projection_matrix_oracle(ring_cameras):
    """F[i, j] equals the textbook [e_j]_x P_j P_i^+ up to scale."""
    F = fundamental_matrices(ring_cameras)
    P = ring_cameras.projection_matrices().numpy()
    C = np.concatenate([ring_cameras.centers().numpy(), np.ones((5, 1))], axis=1)
    for i in range(5):
        for j in range(5):
            if i == j:
                assert np.all(F[i, j] == 0)
                continue
            e = P[j] @ C[i]
            ex = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
            ref = ex @ P[j] @ np.linalg.pinv(P[i])
            a, b = F[i, j] / np.linalg.norm(F[i, j]), ref / np.linalg.norm(ref)
            assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-9


def test_epipolar_distance_vectorised_matches_loop(ring_cameras, rng):
    people = random_people(rng, 3)
    views = make_views(ring_cameras, people, rng, noise_px=3.0)
    uv, score, view_of = _stack_detections(ring_cameras, views)
    score[0, :5] = 0.0  # some missing joints
    F = fundamental_matrices(ring_cameras)
    D = epipolar_distances(F, uv, score, view_of, 0.0)
    N = len(view_of)
    for a in range(N):
        for b in range(N):
            ok = (score[a] > 0) & (score[b] > 0)
            d = []
            for src, dst in ((a, b), (b, a)):
                dist = []
                for k in np.nonzero(ok)[0]:
                    line = F[view_of[src], view_of[dst]] @ np.append(uv[src, k], 1.0)
                    dist.append(abs(np.append(uv[dst, k], 1.0) @ line) / max(np.hypot(*line[:2]), 1e-12))
                d.append(np.mean(dist))
            assert D[a, b] == pytest.approx(0.5 * (d[0] + d[1]), rel=1e-9, abs=1e-9)


def test_undistortion_makes_true_matches_epipolar(ring_cameras, rng):
    cams = _distorted_rig(ring_cameras)
    views = make_views(cams, random_people(rng, 2), rng, noise_px=0.0)
    uv, score, view_of = _stack_detections(cams, views)
    D = epipolar_distances(fundamental_matrices(cams), uv, score, view_of, 0.0)
    ids = np.concatenate([v.person_ids for v in views])
    true = (ids[:, None] == ids[None, :]) & (view_of[:, None] != view_of[None, :])
    assert D[true].max() < 1e-3
    assert D[~true & (view_of[:, None] != view_of[None, :])].min() > 5.0


def test_affinity_is_symmetric_in_unit_range_and_nan_free(ring_cameras, rng):
    views = list(make_views(ring_cameras, random_people(rng, 3), rng))
    views[1] = ViewDetections(poses=np.zeros((1, 15, 3)))  # a detection with no joints
    A = geometric_affinity(ring_cameras, views, MvPoseConfig())
    assert np.isfinite(A).all() and np.allclose(A, A.T) and A.min() >= 0 and A.max() <= 1
    first_v1 = sum(v.num_detections for v in views[:1])
    assert np.all(A[first_v1, :first_v1] == 0)


# --------------------------------------------------------------------------- matching
@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=1, max_size=8))
def test_capped_simplex_projection_matches_bisection(values):
    v = np.array(values)
    x = project_capped_simplex(v[None])[0]
    if np.maximum(v, 0).sum() <= 1:
        ref = np.maximum(v, 0)
    else:
        lo, hi = 0.0, float(v.max())
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.maximum(v - mid, 0).sum() > 1 else (lo, mid)
        ref = np.maximum(v - 0.5 * (lo + hi), 0)
    np.testing.assert_allclose(x, ref, atol=1e-9)


@pytest.mark.parametrize("dual_stochastic", [False, True])
def test_svt_converges_and_respects_constraints(ring_cameras, rng, dual_stochastic):
    views = make_views(ring_cameras, random_people(rng, 4), rng, noise_px=2.0)
    cfg = MvPoseConfig(dual_stochastic=dual_stochastic)
    W = geometric_affinity(ring_cameras, views, cfg)
    res = match_svt(W, [4] * 5, cfg)
    assert res.converged and res.iterations < cfg.max_iters
    assert res.primal[-1] < cfg.tol and res.dual[-1] < cfg.tol
    assert res.primal[-1] < 0.05 * res.primal[0]
    X = res.X
    assert np.allclose(X, X.T) and X.min() >= 0 and X.max() <= 1 and np.allclose(np.diag(X), 1)
    for v in range(5):
        block = X[4 * v:4 * v + 4, 4 * v:4 * v + 4]
        assert np.allclose(block, np.eye(4))
    if dual_stochastic:
        for i in range(5):
            for j in range(5):
                if i != j:
                    B = X[4 * i:4 * i + 4, 4 * j:4 * j + 4]
                    assert B.sum(0).max() < 1 + 1e-2 and B.sum(1).max() < 1 + 1e-2


def test_decode_equals_connected_components_without_conflicts(rng):
    view_of = np.repeat(np.arange(4), 3)
    members = [rng.permutation(3) for _ in range(4)]  # person p = detection members[v][p] of view v
    X = np.eye(12)
    for p in range(3):
        ids = [3 * v + members[v][p] for v in range(4) if not (p == 2 and v == 3)]
        for a in ids:
            for b in ids:
                X[a, b] = 1.0
    clusters = decode_clusters(X, X, view_of, MvPoseConfig())
    _, labels = connected_components(X > 0.5, directed=False)
    ref = [sorted(np.nonzero(labels == k)[0].tolist()) for k in np.unique(labels)]
    assert sorted(sorted(c) for c in clusters) == sorted(c for c in ref if len(c) >= 2)


def test_decode_splits_component_with_two_detections_of_one_view():
    # detections 0, 1 in view 0; 2 in view 1; 3 in view 2. 0-2 strong, 1-2 weak, 2-3 strong.
    view_of = np.array([0, 0, 1, 2])
    X = np.eye(4)
    X[0, 2] = X[2, 0] = 0.9
    X[1, 2] = X[2, 1] = 0.6
    X[2, 3] = X[3, 2] = 0.95
    clusters = decode_clusters(X, X, view_of, MvPoseConfig())
    assert sorted(sorted(c) for c in clusters) == [[0, 2, 3]]


# --------------------------------------------------------------------------- solver
def test_hand_made_two_views_two_people(ring_cameras, rng):
    cams = ring_cameras.subset([0, 1])
    views = make_views(cams, random_people(rng, 2), rng, noise_px=1.0)
    a = solve_mvpose(cams, views)
    assert a.method == "mvpose" and a.edges.shape == (2, 2)
    assert _perfect(association_to_ids(a.edges, views), 2, {0: 2, 1: 2})


def test_hand_made_three_views_three_people_one_hidden(ring_cameras, rng):
    cams = ring_cameras.subset([0, 2, 3])
    views = make_views(cams, random_people(rng, 3), rng, noise_px=1.0, hidden={1: [0]})
    a = solve_mvpose(cams, views)
    assert _perfect(association_to_ids(a.edges, views), 3, {0: 2, 1: 3, 2: 3})


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("dual_stochastic", [False, True])
def test_synthetic_five_views_four_people(ring_cameras, seed, dual_stochastic):
    rng = np.random.default_rng(100 + seed)
    views = make_views(ring_cameras, random_people(rng, 4), rng, noise_px=2.0)
    a = solve_mvpose(ring_cameras, views, MvPoseConfig(dual_stochastic=dual_stochastic))
    assert _perfect(association_to_ids(a.edges, views), 4, {p: 5 for p in range(4)})
    assert torch.all(a.scores[:-1] >= a.scores[1:])


def test_person_seen_in_single_view_is_not_a_person(ring_cameras, rng):
    hidden = {v: [3] for v in range(1, 5)}  # person 3 only in view 0
    views = make_views(ring_cameras, random_people(rng, 4), rng, noise_px=2.0, hidden=hidden)
    a = solve_mvpose(ring_cameras, views)
    ids = association_to_ids(a.edges, views)
    assert _perfect(ids, 3, {p: 5 for p in range(3)})


def test_duplicate_detection_goes_to_one_person_only(ring_cameras, rng):
    views = list(make_views(ring_cameras, random_people(rng, 4), rng, noise_px=2.0))
    dup = views[2].poses[1].copy()
    dup[:, :2] += rng.normal(0, 3.0, (15, 2))
    views[2] = ViewDetections(poses=np.concatenate([views[2].poses, dup[None]]),
                              person_ids=np.append(views[2].person_ids, views[2].person_ids[1]))
    a = solve_mvpose(ring_cameras, views)
    ids = association_to_ids(a.edges, views)
    assert _perfect(ids, 4, {p: 5 for p in range(4)})


def test_one_view_and_no_detections_give_no_people(ring_cameras, rng):
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, hidden={v: [0, 1] for v in range(1, 5)})
    assert solve_mvpose(ring_cameras, views).num_people == 0
    empty = tuple(ViewDetections.empty() for _ in range(5))
    a = solve_mvpose(ring_cameras, empty)
    assert a.edges.shape == (0, 5) and a.scores.shape == (0,)
    one = ring_cameras.subset([0])
    assert solve_mvpose(one, make_views(one, people, rng)).num_people == 0


def test_single_person_needs_fixed_normalisation(ring_cameras, rng):
    """Global z-scoring (MvPose) is arbitrary for a lone person (see module docs); "fixed" is not."""
    views = make_views(ring_cameras, random_people(rng, 1), rng, noise_px=1.0)
    a = solve_mvpose(ring_cameras, views, MvPoseConfig(affinity_normalisation="fixed"))
    assert _perfect(association_to_ids(a.edges, views), 1, {0: 5})


def test_fixed_normalisation_on_crowd(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 4), rng, noise_px=2.0)
    a = solve_mvpose(ring_cameras, views, MvPoseConfig(affinity_normalisation="fixed"))
    assert _perfect(association_to_ids(a.edges, views), 4, {p: 5 for p in range(4)})


def test_appearance_hook_is_fused(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 3), rng, noise_px=2.0)
    ids = np.concatenate([v.person_ids for v in views])
    same = (ids[:, None] == ids[None, :]).astype(float)
    a = solve_mvpose(ring_cameras, views, appearance=lambda vs: same)
    assert _perfect(association_to_ids(a.edges, views), 3)
    assert solve_mvpose(ring_cameras, views, appearance=lambda vs: np.zeros_like(same)).num_people == 0
    with pytest.raises(DisposeInputError, match="appearance"):
        solve_mvpose(ring_cameras, views, appearance=lambda vs: np.zeros((2, 2)))


def test_bad_input_is_reported(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    with pytest.raises(DisposeInputError, match="views"):
        solve_mvpose(ring_cameras, views[:3])
    with pytest.raises(DisposeInputError, match="affinity_normalisation"):
        solve_mvpose(ring_cameras, views, MvPoseConfig(affinity_normalisation="bogus"))
    with pytest.raises(DisposeInputError, match="poses"):  # refused where the view is built
        solve_mvpose(ring_cameras, (ViewDetections(poses=np.zeros((2, 15, 2))),) + views[1:])


def test_vectorised_block_projection_matches_per_block_loop(rng):
    from dispose.solvers.mvpose import _project_blocks_substochastic, _project_constraints
    counts = [3, 1, 4, 2]
    bounds = np.concatenate([[0], np.cumsum(counts)])
    X = rng.uniform(0, 1, (10, 10))
    X = 0.5 * (X + X.T)
    cfg = MvPoseConfig(dual_stochastic=True)
    got = _project_constraints(X.copy(), bounds, cfg)
    ref = _project_constraints(X.copy(), bounds, MvPoseConfig(dual_stochastic=False))  # clipped, symmetric
    for i in range(4):
        for j in range(i + 1, 4):
            si, sj = slice(bounds[i], bounds[i + 1]), slice(bounds[j], bounds[j + 1])
            ref[si, sj] = _project_blocks_substochastic(ref[si, sj], cfg.dual_stochastic_inner_iters)
            ref[sj, si] = ref[si, sj].T
    np.testing.assert_allclose(got, ref, atol=1e-12)


# --------------------------------------------------------------------------- real calibration
CMU0 = ("00_03", "00_06", "00_12", "00_13", "00_23")


def _panoptic_rig(calib_file) -> Cameras:
    import json
    cams = {c["name"]: c for c in json.loads(calib_file.read_text())["cameras"]}
    sel = [cams[n] for n in CMU0]
    return Cameras.create(K=[c["K"] for c in sel], R=[c["R"] for c in sel],
                          t=np.array([np.ravel(c["t"]) for c in sel]) * 10.0,  # cm -> mm
                          dist=[c["distCoef"] for c in sel], image_size=[c["resolution"] for c in sel],
                          names=CMU0)


def test_real_panoptic_rig_ground_truth_projections(data_root):
    """Real CMU0 calibration with distortion; GT 3D poses projected, visible people only, 2 px noise."""
    import json
    from dispose.solvers.pose_triangulation import triangulate_people
    seq = data_root / "panoptic" / "160906_band1"
    cams = _panoptic_rig(seq / "calibration_160906_band1.json")
    rng = np.random.default_rng(0)
    files = sorted((seq / "hdPose3d_stage1_coco19").glob("*.json"))[::2]
    assert files
    for f in files:
        bodies = json.loads(f.read_text())["bodies"]
        gt = np.array([np.asarray(b["joints19"]).reshape(19, 4)[:15] for b in bodies])
        pts = gt[..., :3] * 10.0  # cm -> mm
        uv = cams.project(torch.as_tensor(pts))[0].numpy()  # (V, P, 15, 2)
        inside = cams.inside_image(torch.as_tensor(uv)).numpy() & (gt[None, ..., 3] > 0.1)
        views = []
        for v in range(5):
            seen = [p for p in range(len(gt)) if inside[v, p].sum() >= 10]
            det = np.zeros((len(seen), 15, 3))
            det[..., :2] = uv[v, seen] + rng.normal(0, 2.0, (len(seen), 15, 2))
            det[..., 2] = np.where(inside[v, seen], 0.9, 0.0)
            views.append(ViewDetections(poses=det, person_ids=np.array(seen, dtype=np.int64)))
        a = solve_mvpose(cams, tuple(views))
        expected = {p: sum(p in v.person_ids for v in views) for p in range(len(gt))}
        multi = [p for p, n in expected.items() if n >= 2]
        ids = association_to_ids(a.edges, tuple(views))
        assert sorted({x for r in ids for x in r if x >= 0}) == multi, f.name
        assert all(len({x for x in r if x >= 0}) == 1 and sum(x >= 0 for x in r) == expected[max(r)]
                   for r in ids), f.name
        tri = triangulate_people(cams, tuple(views), a)
        person = [max(r) for r in ids]
        err = np.linalg.norm(tri.poses - pts[person], axis=-1)[tri.valid]
        assert np.median(err) < 10.0, f.name


def test_real_shelf_detections_give_consistent_people(data_root):
    """Real Mask R-CNN + HRNet COCO-17 detections (VoxelPose sample, 3 Shelf frames): every person
    found is geometrically consistent (small reprojection error, plausible hip height)."""
    import json
    import pickle
    from dispose.data.skeletons import to_panoptic15
    from dispose.solvers.pose_triangulation import triangulate_people
    root = data_root / "voxelpose_format_samples" / "shelf"
    calib = json.loads((root / "calibration_shelf.json").read_text())
    keys = sorted(calib, key=int)
    R = np.array([calib[k]["R"] for k in keys])
    centre = np.array([np.ravel(calib[k]["T"]) for k in keys])  # x_cam = R (X - T)
    K = [[[calib[k]["fx"], 0, calib[k]["cx"]], [0, calib[k]["fy"], calib[k]["cy"]], [0, 0, 1]] for k in keys]
    cams = Cameras.create(K, R, -np.einsum("vij,vj->vi", R, centre), None, [[1032, 776]] * 5)
    with open(root / "pred_shelf_maskrcnn_hrnet_coco.pkl", "rb") as f:
        preds = pickle.load(f)
    for frame in range(3):
        views = tuple(ViewDetections(poses=to_panoptic15(np.array([d["pred"] for d in preds[f"{v}_{frame}"]]),
                                                         "coco17"), source_joint_set="coco17") for v in range(5))
        a = solve_mvpose(cams, views)
        tri = triangulate_people(cams, views, a)
        strong = a.views_per_person().numpy() >= 3
        assert strong.sum() >= 3
        assert np.median(tri.reproj_error[strong][tri.valid[strong]]) < 10.0
        hip_height = tri.poses[strong, 2, 2]
        assert ((hip_height > 600) & (hip_height < 1100)).all()
