"""The 2D detector model: oracle preset, noise statistics, occlusion, truncation, false positives."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.data.synthetic.detection import DetectionNoiseConfig, project_np, synthesize_detections
from dispose.data.synthetic.poses import sample_poses
from dispose.data.synthetic.rigs import RigConfig, ring_rig
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras

CLEAN = DetectionNoiseConfig.clean()
QUIET = replace(CLEAN, score_base=(0.6, 0.95), score_std=0.08)  # clean geometry, realistic scores


def _people(rng, n=4, area=(2000.0, 2000.0)):
    return sample_poses(rng, n, "standing", area_mm=area, min_root_distance_mm=600.0)


def _by_id(view):
    return {int(i): p for i, p in zip(view.person_ids, view.poses)}


def test_project_np_matches_cameras(rng):
    cams = ring_rig(rng, 4, cfg=RigConfig(dist_std=(0.1, 0.02, 0.005, 0.005)))
    X = _people(rng)
    uv, depth = project_np(cams, X)
    uv_t, depth_t = cams.project(torch.as_tensor(X))
    assert np.abs(uv - uv_t.numpy()).max() < 1e-9 and np.abs(depth - depth_t.numpy()).max() < 1e-9


@pytest.mark.parametrize("distorted", [False, True])
def test_clean_preset_is_exact_projection(rng, ring_cameras, distorted):
    cams = ring_cameras
    if distorted:
        cams = replace(cams, dist=torch.tensor([[0.05, 0.01, 0.001, -0.001, 0, 0, 0, 0]], dtype=cams.dtype).expand(5, 8).clone())
    X = _people(rng)
    views = synthesize_detections(cams, X, None, CLEAN, rng)
    uv, _ = cams.project(torch.as_tensor(X))
    inside = cams.inside_image(uv).numpy()
    for v, view in enumerate(views):
        assert view.poses.shape[1:] == (15, 3) and view.source_joint_set == "panoptic15"
        for pid, det in _by_id(view).items():
            seen = det[:, 2] > 0
            np.testing.assert_array_equal(seen, inside[v, pid])
            assert np.abs(det[seen, :2] - uv[v, pid][seen].numpy()).max() < 1e-6
            np.testing.assert_array_equal(det[seen, 2], 1.0)
        assert set(_by_id(view)) == {p for p in range(4) if inside[v, p].any()}


def test_pixel_noise_statistics(rng, ring_cameras):
    cfg = replace(CLEAN, pixel_sigma_ratio=0.02, pixel_sigma_px=1.0)
    X = _people(rng, 3)
    uv, _ = project_np(ring_cameras, X)
    inside = np.ones(uv.shape[:3], bool)
    size = np.stack([(uv[v, p].max(0) - uv[v, p].min(0)).max() for v in range(5) for p in range(3)]).reshape(5, 3)
    sigma = cfg.pixel_sigma_ratio * size[..., None] * np.asarray(cfg.joint_sigma_scale) + cfg.pixel_sigma_px
    z = []
    for seed in range(60):
        views = synthesize_detections(ring_cameras, X, None, replace(cfg, truncate=False), np.random.default_rng(seed))
        for v, view in enumerate(views):
            for pid, det in _by_id(view).items():
                z.append((det[:, :2] - uv[v, pid]) / sigma[v, pid][:, None])
    z = np.concatenate(z)
    assert inside.all() and z.size > 10000
    assert abs(z.mean()) < 0.05 and abs(z.std() - 1.0) < 0.05


def test_miss_rates_and_scores(rng, ring_cameras):
    cfg = replace(QUIET, joint_miss_prob=0.2, person_miss_prob=0.1, low_score_prob=0.1)
    X = _people(rng, 4, area=(1000.0, 1000.0))
    missing, people, scores = [], [], []
    for seed in range(40):
        views = synthesize_detections(ring_cameras, X, None, replace(cfg, occlusion_box_scale=0.0),
                                      np.random.default_rng(seed))
        for view in views:
            people.append(view.num_detections)
            missing.append((view.poses[..., 2] == 0).mean())
            scores.append(view.poses[..., 2][view.poses[..., 2] > 0])
    scores = np.concatenate(scores)
    assert abs(np.mean(missing) - 0.2) < 0.03
    assert abs(np.mean(people) / 4 - 0.9) < 0.04
    assert scores.min() > 0 and scores.max() <= 1.0
    assert abs((scores < QUIET.score_base[0] - 3 * QUIET.score_std).mean() - 0.1 * 0.8) < 0.03  # low scores


def _line_of_sight(cams, v, near=3000.0, far=5000.0):
    """Two standing people on the ray from camera v through the target: one near, one far."""
    C = cams.centers()[v].numpy()
    direction = np.array([-C[0], -C[1], 0.0]) / np.hypot(C[0], C[1])
    base = sample_poses(np.random.default_rng(1), 1, "standing", area_mm=(0.0, 0.0))[0]
    base = base - base[2] * [1, 1, 0]
    return np.stack([base + (C * [1, 1, 0] + near * direction), base + (C * [1, 1, 0] + far * direction)])


def test_occlusion_drops_or_downweights_the_farther_person(ring_cameras):
    X = _line_of_sight(ring_cameras, 0)
    uv, _ = project_np(ring_cameras, X)
    lo, hi = uv[0, 0].min(axis=0), uv[0, 0].max(axis=0)
    behind = ((uv[0, 1] >= lo) & (uv[0, 1] <= hi)).all(axis=-1)  # far joints inside the near box
    assert behind.sum() >= 8
    cfg = replace(CLEAN, occlusion_drop_prob=1.0, occlusion_box_scale=1.0)
    dets = _by_id(synthesize_detections(ring_cameras, X, None, cfg, np.random.default_rng(0))[0])
    assert (dets[0][:, 2] > 0).all()  # the near person is untouched
    far = dets[1][:, 2] > 0 if 1 in dets else np.zeros(15, bool)
    np.testing.assert_array_equal(far, ~behind)
    weak = replace(QUIET, occlusion_score_factor=0.5, occlusion_box_scale=1.0, score_base=(1.0, 1.0), score_std=0.0)
    dets = _by_id(synthesize_detections(ring_cameras, X, None, weak, np.random.default_rng(0))[0])
    assert (dets[0][:, 2] == 1.0).all()
    np.testing.assert_array_equal(dets[1][:, 2], np.where(behind, 0.5, 1.0))
    # a smaller occluder box hides fewer joints
    small = _by_id(synthesize_detections(ring_cameras, X, None, replace(cfg, occlusion_box_scale=0.5),
                                         np.random.default_rng(0))[0])
    assert (small[1][:, 2] > 0).sum() > far.sum()


def test_truncation_drops_joints_outside_the_image(rng):
    cams = Cameras.from_lookat(torch.tensor([[0.0, -4000.0, 1000.0]]), torch.tensor([[0.0, 0.0, 1000.0]]),
                               1000.0, (800, 600))
    base = sample_poses(np.random.default_rng(2), 1, "standing", area_mm=(0.0, 0.0))
    shifts = np.array([0.0, 1800.0, 5000.0])  # centred, cut by the right border, fully outside
    X = np.concatenate([base + [s, 0.0, 0.0] for s in shifts])
    view = synthesize_detections(cams, X, None, CLEAN, rng)[0]
    dets = _by_id(view)
    uv, _ = project_np(cams, X)
    assert (dets[0][:, 2] > 0).all()
    assert 2 not in dets
    seen = dets[1][:, 2] > 0
    assert 0 < seen.sum() < 15
    np.testing.assert_array_equal(seen, uv[0, 1, :, 0] <= 799.5)
    strict = synthesize_detections(cams, X, None, replace(CLEAN, min_visible_joints=15), rng)[0]
    assert sorted(strict.person_ids.tolist()) == [0]


def test_false_positives_have_id_minus_one(rng, ring_cameras):
    cfg = replace(QUIET, false_positive_rate=3.0)
    views = synthesize_detections(ring_cameras, np.zeros((0, 15, 3)), None, cfg, rng)
    assert sum(v.num_detections for v in views) > 5
    for view in views:
        assert view.person_ids.dtype == np.int64 and (view.person_ids == -1).all()
        p = view.poses
        seen = p[..., 2] > 0
        assert (seen.sum(axis=1) >= cfg.min_visible_joints).all()
        assert (p[..., 0][seen] >= -0.5).all() and (p[..., 0][seen] <= 999.5).all()
        assert (p[..., 2][seen] <= 1.0).all() and (p[..., 2][seen] > 0).all()
        assert (p[~seen] == 0).all()
    mixed = synthesize_detections(ring_cameras, _people(rng, 2), None, cfg, rng)
    ids = np.concatenate([v.person_ids for v in mixed])
    assert set(ids.tolist()) == {-1, 0, 1}
    fp_scores = np.concatenate([v.poses[v.person_ids == -1][..., 2] for v in views])
    lo, hi = cfg.false_positive_score
    assert lo < fp_scores[fp_scores > 0].mean() < hi  # a per-person base in range plus joint jitter


def test_outliers_jump_by_the_configured_amount(rng, ring_cameras):
    X = _people(rng, 1, area=(0.0, 0.0))
    uv, _ = project_np(ring_cameras, X)
    cfg = replace(CLEAN, outlier_prob=1.0, outlier_shift=(0.3, 0.3), truncate=False)
    views = synthesize_detections(ring_cameras, X, None, cfg, rng)
    for v, view in enumerate(views):
        size = (uv[v, 0].max(0) - uv[v, 0].min(0)).max()
        np.testing.assert_allclose(np.linalg.norm(view.poses[0, :, :2] - uv[v, 0], axis=-1), 0.3 * size)


def test_gt_visibility_and_invalid_joints(rng, ring_cameras):
    X = _people(rng, 2)
    vis = np.ones((2, 15), bool)
    vis[0, [5, 11]] = False
    X[1, 1] = np.nan
    views = synthesize_detections(ring_cameras, X, vis, CLEAN, rng)
    for view in views:
        d = _by_id(view)
        assert (d[0][[5, 11], 2] == 0).all() and d[1][1, 2] == 0
        assert np.isfinite(view.poses).all()


def test_reproducible_with_seed(ring_cameras):
    X = _people(np.random.default_rng(3), 4)
    cfg = DetectionNoiseConfig()
    a = synthesize_detections(ring_cameras, X, None, cfg, np.random.default_rng(11))
    b = synthesize_detections(ring_cameras, X, None, cfg, np.random.default_rng(11))
    c = synthesize_detections(ring_cameras, X, None, cfg, np.random.default_rng(12))
    for va, vb in zip(a, b):
        np.testing.assert_array_equal(va.poses, vb.poses)
        np.testing.assert_array_equal(va.person_ids, vb.person_ids)
    assert any(va.poses.shape != vc.poses.shape or not np.allclose(va.poses, vc.poses) for va, vc in zip(a, c))


def test_one_view_no_people():
    cams = ring_rig(None, 1)
    views = synthesize_detections(cams, np.zeros((0, 15, 3)), None, DetectionNoiseConfig(), np.random.default_rng(0))
    assert len(views) == 1 and views[0].poses.shape[1:] == (15, 3) and (views[0].person_ids == -1).all()
    views = synthesize_detections(cams, np.zeros((0, 15, 3)), None, CLEAN, np.random.default_rng(0))
    assert views[0].poses.shape == (0, 15, 3) and views[0].person_ids.shape == (0,)


def test_bad_inputs(ring_cameras):
    with pytest.raises(DisposeInputError, match="poses_mm"):
        synthesize_detections(ring_cameras, np.zeros((2, 14, 3)))
    with pytest.raises(DisposeInputError, match="visible"):
        synthesize_detections(ring_cameras, np.zeros((2, 15, 3)), np.ones((3, 15), bool))
    with pytest.raises(DisposeInputError, match="joint_sigma_scale"):
        DetectionNoiseConfig(joint_sigma_scale=(1.0,))
    with pytest.raises(DisposeInputError, match="joint_miss_prob"):
        DetectionNoiseConfig(joint_miss_prob=1.5)
