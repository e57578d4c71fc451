"""Synthetic frames and simulated detections for real frames."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.data.frames import Frame, ViewDetections
from dispose.data.synthetic.bank import PoseBank
from dispose.data.synthetic.detection import DetectionNoiseConfig, project_np
from dispose.data.synthetic.poses import sample_local_poses
from dispose.data.synthetic.rigs import ring_rig
from dispose.data.synthetic.scene import SceneConfig, generate_frames, simulate_detections
from dispose.errors import DisposeInputError

CLEAN = DetectionNoiseConfig.clean()


def _arrays(frames):
    out = []
    for f in frames:
        out += [f.gt.poses, f.cameras.R.numpy(), f.cameras.K.numpy()]
        out += [a for v in f.views for a in (v.poses, v.person_ids)]
    return out


def _same(a, b):
    return len(a) == len(b) and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


def test_frames_have_gt_views_and_meta():
    cfg = SceneConfig(num_people=(2, 4), num_views=4, seed=3)
    frames = generate_frames(cfg, 5)
    assert [f.index for f in frames] == list(range(5))
    for f in frames:
        P = f.gt.num_people
        assert 2 <= P <= 4 and f.gt.poses.shape == (P, 15, 3) and f.gt.visible.all()
        assert f.gt.joint_set == "panoptic15" and f.gt.ids.tolist() == list(range(P))
        assert f.num_views == 4 and f.cameras.num_views == 4
        assert f.meta["synthetic"] is True and len(f.meta["activities"]) == P
        for v in f.views:
            assert v.poses.shape[1:] == (15, 3) and v.person_ids.shape == (v.num_detections,)
            assert set(v.person_ids.tolist()) <= set(range(-1, P))
        roots = f.gt.poses[:, 2, :2]
        d = np.linalg.norm(roots[:, None] - roots[None], axis=-1) + np.eye(P) * 1e9
        assert d.min() >= cfg.min_root_distance_mm
        assert np.all(np.abs(roots) <= np.asarray(cfg.area_mm) / 2)


def test_reproducible_prefix_and_seed():
    cfg = SceneConfig(num_people=(1, 4), seed=5, rig="random", rig_per_frame=True)
    a, b = generate_frames(cfg, 4), generate_frames(cfg, 4)
    assert _same(_arrays(a), _arrays(b))
    assert _same(_arrays(a[:2]), _arrays(generate_frames(cfg, 2)))  # the first frames do not depend on the count
    assert not _same(_arrays(a), _arrays(generate_frames(replace(cfg, seed=6), 4)))


def test_noise_config_leaves_people_and_rig_unchanged():
    cfg = SceneConfig(seed=2)
    noisy, clean = generate_frames(cfg, 3), generate_frames(replace(cfg, noise=CLEAN), 3)
    for f, g in zip(noisy, clean):
        np.testing.assert_array_equal(f.gt.poses, g.gt.poses)
        assert f.cameras.R.equal(g.cameras.R)


def test_rig_shared_or_per_frame():
    shared = generate_frames(SceneConfig(seed=1), 3)
    assert all(f.cameras is shared[0].cameras for f in shared)
    fresh = generate_frames(SceneConfig(seed=1, rig_per_frame=True, rig="dome"), 3)
    assert not fresh[0].cameras.t.equal(fresh[1].cameras.t)


def test_clean_detections_project_to_gt():
    frames = generate_frames(SceneConfig(num_people=(3, 3), noise=CLEAN, seed=4), 3)
    for f in frames:
        uv, _ = project_np(f.cameras, f.gt.poses)
        for v, view in enumerate(f.views):
            assert (view.person_ids >= 0).all()
            for pid, det in zip(view.person_ids, view.poses):
                seen = det[:, 2] > 0
                assert seen.any() and np.abs(det[seen, :2] - uv[v, pid][seen]).max() < 1e-6


def test_one_view_and_no_people():
    frames = generate_frames(SceneConfig(num_people=(0, 0), num_views=1, noise=CLEAN), 2)
    for f in frames:
        assert f.gt.poses.shape == (0, 15, 3) and f.gt.ids.shape == (0,)
        assert f.num_views == 1 and f.views[0].poses.shape == (0, 15, 3)
    with_fp = generate_frames(SceneConfig(num_people=(0, 0), num_views=1,
                                          noise=DetectionNoiseConfig(false_positive_rate=5.0)), 2)
    assert all((v.person_ids == -1).all() for f in with_fp for v in f.views)


def test_bank_and_mixed_sources():
    bank = PoseBank.from_array(sample_local_poses(np.random.default_rng(0), 3, "arms_raised"))
    frames = generate_frames(SceneConfig(pose_source="bank", num_people=(2, 2)), 3, bank=bank)
    heights = np.sort(bank.poses[:, :, 2], axis=None)
    for f in frames:
        assert f.meta["activities"] == ("bank", "bank")
        assert np.isin(np.round(f.gt.poses[..., 2], 6), np.round(heights, 6)).all()
    mixed = generate_frames(SceneConfig(pose_source="mixed", num_people=(4, 4)), 10, bank=bank)
    acts = [a for f in mixed for a in f.meta["activities"]]
    assert 5 < acts.count("bank") < 35
    weighted = generate_frames(SceneConfig(activities=("sitting", "walking"), activity_weights=(1.0, 0.0)), 3)
    assert {a for f in weighted for a in f.meta["activities"]} == {"sitting"}


def test_real_rig_places_people_in_its_volume():
    cams = ring_rig(None, 3)
    from dataclasses import replace as dreplace
    moved = dreplace(cams, t=cams.t - torch.einsum("vij,j->vi", cams.R, torch.tensor([5000.0, 1000.0, 0.0],
                                                                                    dtype=torch.float64)))
    frames = generate_frames(SceneConfig(rig="real", num_people=(1, 3), area_mm=(1000.0, 1000.0)), 3, cameras=moved)
    for f in frames:
        assert f.cameras is moved
        assert np.all(np.abs(f.gt.poses[:, 2, :2] - [5000.0, 1000.0]) <= 500.0 + 1e-6)


def test_config_round_trips_through_dicts():
    from dispose.configio import config_from_dict, config_to_dict
    cfg = SceneConfig(num_people=(0, 2), rig="dome", activities=("sitting",), area_center_mm=(1.0, 2.0),
                      noise=DetectionNoiseConfig.clean())
    assert config_from_dict(SceneConfig, config_to_dict(cfg)) == cfg
    assert config_from_dict(SceneConfig, config_to_dict(SceneConfig())) == SceneConfig()


def test_config_errors():
    with pytest.raises(DisposeInputError, match="cameras"):
        generate_frames(SceneConfig(rig="real"), 1)
    with pytest.raises(DisposeInputError, match="rig='real'"):
        generate_frames(SceneConfig(), 1, cameras=ring_rig(None, 2))
    with pytest.raises(DisposeInputError, match="bank"):
        generate_frames(SceneConfig(pose_source="mixed"), 1)
    for bad in (dict(num_people=(3, 1)), dict(rig="cube"), dict(pose_source="x"), dict(activities=("dance",)),
                dict(activity_weights=(1.0,)), dict(num_views=0), dict(area_center_mm=(1.0,))):
        with pytest.raises(DisposeInputError):
            SceneConfig(**bad)
    with pytest.raises(DisposeInputError, match="area_mm"):
        generate_frames(SceneConfig(num_people=(8, 8), area_mm=(1000.0, 1000.0)), 1)


def test_simulate_detections_on_given_frames():
    src = generate_frames(SceneConfig(num_people=(3, 3), seed=9), 2)
    real = [replace(f, views=tuple(ViewDetections.empty() for _ in f.views), meta={"dataset": "x"}) for f in src]
    a = simulate_detections(real, CLEAN, seed=1)
    b = simulate_detections(real, CLEAN, seed=1)
    assert _same(_arrays(a), _arrays(b))
    assert a[0].meta == {"dataset": "x", "simulated_detections": 1}
    assert a[0].cameras is real[0].cameras and a[0].gt is real[0].gt
    assert sum(v.num_detections for v in a[0].views) >= 10
    noisy = simulate_detections(real, DetectionNoiseConfig(), seed=2)
    assert not _same(_arrays(a), _arrays(noisy))
    # the frame's own detections do not depend on which other frames are passed
    assert _same(_arrays(simulate_detections(real[1:], CLEAN, seed=1)), _arrays(a[1:]))
    with pytest.raises(DisposeInputError, match="ground truth"):
        simulate_detections([Frame(index=0, cameras=src[0].cameras, views=src[0].views)])


def test_simulate_detections_on_panoptic(data_root):
    from dispose.data.panoptic import load_panoptic
    seq = data_root / "panoptic" / "160906_band1"
    if not seq.is_dir():
        pytest.skip("no panoptic band1")
    frames = load_panoptic(seq, setup="CMU0", frames=None)[:3]
    out = simulate_detections(frames, DetectionNoiseConfig(), seed=0)
    for f, g in zip(frames, out):
        assert g.num_views == f.num_views == 5
        found = {int(i) for v in g.views for i in v.person_ids if i >= 0}
        assert found == set(range(f.gt.num_people))  # every person is seen somewhere
        for v in g.views:
            uv = v.poses[..., :2][v.poses[..., 2] > 0]
            assert np.isfinite(uv).all()
    clean = simulate_detections(frames, CLEAN, seed=0)[0]
    uv, _ = project_np(clean.cameras, clean.gt.poses)
    for v, view in enumerate(clean.views):
        for pid, det in zip(view.person_ids, view.poses):
            seen = det[:, 2] > 0
            assert not (seen & ~clean.gt.visible[pid]).any()
            assert np.abs(det[seen, :2] - uv[v, pid][seen]).max() < 1e-6
