"""Root candidates: heatmap NMS peaks (integer / sub-pixel) and detection roots."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.assignment.candidates import (
    CandidateConfig,
    candidates_from_detections,
    heatmap_peaks,
    heatmap_to_image,
)
from dispose.data.frames import ViewDetections
from dispose.errors import DisposeInputError


def gaussians(H, W, centres, sigma=2.0, amps=None, dtype=torch.float64):
    """(H, W) sum of Gaussian blobs at sub-pixel (x, y) centres."""
    y = torch.arange(H, dtype=dtype)[:, None]
    x = torch.arange(W, dtype=dtype)[None, :]
    out = torch.zeros(H, W, dtype=dtype)
    for i, (cx, cy) in enumerate(centres):
        a = 1.0 if amps is None else amps[i]
        out = out + a * torch.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma**2))
    return out


CENTRES = [(10.3, 12.45), (40.7, 30.2), (25.0, 50.6)]


def test_integer_peaks_nms():
    h = gaussians(64, 56, CENTRES)[None]
    c = heatmap_peaks(h, CandidateConfig(top_k=5))
    assert c.valid[0].tolist() == [True, True, True, False, False]
    got = sorted(map(tuple, c.xy_heatmap[0, :3].tolist()))
    want = sorted((float(round(x)), float(round(y))) for x, y in CENTRES)
    assert got == want
    assert (c.xy_heatmap[0, 3:] == 0).all() and (c.score[0, 3:] == 0).all()
    assert c.heatmap_size == (56, 64)


@pytest.mark.parametrize("refine,tol", [("soft_argmax", 0.03), ("quadratic", 1e-6)])
def test_subpixel_refinement(refine, tol):
    h = gaussians(64, 56, CENTRES)[None]
    c = heatmap_peaks(h, CandidateConfig(top_k=3, refine=refine))
    got = c.xy_heatmap[0]
    want = torch.tensor(CENTRES, dtype=torch.float64)
    d = torch.cdist(got, want).amin(0)
    assert d.max() < tol, d


def test_soft_argmax_beats_integer():
    h = gaussians(64, 56, CENTRES)[None]
    want = torch.tensor(CENTRES, dtype=torch.float64)
    err = {}
    for refine in ("none", "soft_argmax"):
        got = heatmap_peaks(h, CandidateConfig(top_k=3, refine=refine)).xy_heatmap[0]
        err[refine] = torch.cdist(got, want).amin(0).max()
    assert err["soft_argmax"] < 0.2 * err["none"]


def test_threshold_and_topk():
    amps = [0.9, 0.5, 0.18, 0.3]
    centres = [(8, 8), (30, 8), (8, 30), (30, 30)]
    h = gaussians(40, 40, centres, amps=amps)[None]
    c = heatmap_peaks(h, CandidateConfig(top_k=10, threshold=0.2))
    assert int(c.valid.sum()) == 3
    assert torch.allclose(c.score[0, :3], torch.tensor([0.9, 0.5, 0.3], dtype=torch.float64), atol=1e-6)
    c2 = heatmap_peaks(h, CandidateConfig(top_k=2, threshold=0.0))
    assert c2.score.shape == (1, 2) and c2.valid.all()
    assert c2.xy_heatmap[0].tolist() == [[8.0, 8.0], [30.0, 8.0]]
    # MM-OR threshold keeps the weaker one too
    assert int(heatmap_peaks(h, CandidateConfig(threshold=0.15)).valid.sum()) == 4


def test_nms_suppresses_near_neighbours():
    # two peaks 2 px apart: 5x5 NMS keeps one, 3x3 keeps both
    h = torch.zeros(1, 20, 20, dtype=torch.float64)
    h[0, 10, 10] = 1.0
    h[0, 10, 12] = 0.8
    assert int(heatmap_peaks(h, CandidateConfig(nms_kernel=5)).valid.sum()) == 1
    assert int(heatmap_peaks(h, CandidateConfig(nms_kernel=3)).valid.sum()) == 2


def test_batched_views_and_small_maps():
    h = torch.stack([gaussians(16, 16, [(3, 4)]), gaussians(16, 16, [(12, 9), (3, 3)])])
    c = heatmap_peaks(h, CandidateConfig(top_k=3))
    assert c.valid.sum(1).tolist() == [1, 2]
    tiny = heatmap_peaks(torch.rand(2, 2, 2), CandidateConfig(top_k=10, threshold=0.0))
    assert tiny.score.shape == (2, 4)


def test_image_conversion():
    cfg = CandidateConfig(stride=4.0)
    xy = torch.tensor([[[10.0, 5.0]]])
    assert heatmap_to_image(xy, cfg).tolist() == [[[40.0, 20.0]]]
    cfg_c = CandidateConfig(stride=4.0, centre_aligned=True)
    assert heatmap_to_image(xy, cfg_c).tolist() == [[[41.5, 21.5]]]
    A = torch.tensor([[[2.0, 0.0, 100.0], [0.0, 2.0, -50.0]]])
    assert heatmap_to_image(xy, cfg, A).tolist() == [[[180.0, -10.0]]]
    h = gaussians(32, 32, [(10, 5)])[None]
    c = heatmap_peaks(h, cfg, A)
    assert c.xy_image[0, 0].tolist() == [180.0, -10.0]
    assert (c.xy_image[0, 1:] == 0).all()


def test_bad_config_and_input():
    with pytest.raises(DisposeInputError, match="refine"):
        CandidateConfig(refine="dark")
    with pytest.raises(DisposeInputError, match="nms_kernel"):
        CandidateConfig(nms_kernel=4)
    with pytest.raises(DisposeInputError):
        heatmap_peaks(torch.zeros(8, 8))
    with pytest.raises(DisposeInputError):
        heatmap_peaks(torch.zeros(1, 8, 8, dtype=torch.long))


def _pose(root=(100.0, 200.0, 0.9), lhip=(90.0, 210.0, 0.8), rhip=(110.0, 190.0, 0.7)):
    p = np.zeros((15, 3))
    p[2], p[6], p[12] = root, lhip, rhip
    p[0] = (100.0, 100.0, 0.95)
    return p


def test_candidates_from_detections():
    v0 = ViewDetections(poses=np.stack([_pose(), _pose(root=(0, 0, 0.0)), _pose(root=(0, 0, 0), rhip=(0, 0, 0))]))
    v1 = ViewDetections.empty()
    v2 = ViewDetections(poses=np.stack([_pose(root=(5.0, 6.0, 0.05))]))
    c = candidates_from_detections((v0, v1, v2), min_score=0.1)
    assert c.num_nodes == (2, 0, 0)
    assert c.xy[0].tolist() == [[100.0, 200.0], [100.0, 200.0]]
    assert c.score[0].tolist() == pytest.approx([0.9, 0.7])
    assert c.index[0].tolist() == [0, 1]
    assert c.pose[0].shape == (2, 15, 3) and c.pose[1].shape == (0, 15, 3)
    assert c.pose[0][1, 2, 2] == 0.0  # the pose itself is unchanged
    c_all = candidates_from_detections((v0, v1, v2))
    assert c_all.num_nodes == (2, 0, 1)
    c_nohip = candidates_from_detections((v0,), hip_joints=None)
    assert c_nohip.num_nodes == (1,)
    assert c.xy[0].dtype == torch.float64


def test_candidates_from_detections_bad_input():
    with pytest.raises(DisposeInputError, match="poses have shape") as e:  # refused where it is built
        candidates_from_detections((ViewDetections(poses=np.zeros((2, 15))),))
    assert "to_panoptic15" in e.value.fix
    with pytest.raises(DisposeInputError, match=r"\(3, 17, 3\), expected \(N, 15, 3\)"):
        ViewDetections(poses=np.zeros((3, 17, 3)))
    nan = np.stack([_pose()])
    nan[0, 3, 0] = np.nan  # a NaN joint is a missing joint, for every method
    view = ViewDetections(poses=nan)
    assert view.poses[0, 3].tolist() == [0.0, 0.0, 0.0] and np.isfinite(view.poses).all()
    assert candidates_from_detections((view,)).xy[0].shape == (1, 2)
    listed = ViewDetections(poses=_pose()[None].tolist())  # lists (and torch tensors) are converted
    assert isinstance(listed.poses, np.ndarray) and listed.poses.shape == (1, 15, 3)
    assert ViewDetections(poses=[]).poses.shape == (0, 15, 3)


def test_single_hip_root_estimate_rules():
    p = np.zeros((1, 15, 3))
    p[0, 6] = (100.0, 200.0, 0.8)  # l_hip only
    p[0, 3], p[0, 9] = (110.0, 100.0, 0.9), (50.0, 100.0, 0.6)  # l_shoulder, r_shoulder
    view = ViewDetections(poses=p)
    assert candidates_from_detections((view,)).num_nodes == (0,)  # release: no node
    c = candidates_from_detections((view,), shoulder_joints=(3, 9), hip_shoulder_ratio=0.5)
    # hip + 0.5 * 0.5 * (r_sh - l_sh) = (100, 200) + 0.25 * (-60, 0)
    assert c.xy[0].tolist() == [[85.0, 200.0]] and c.score[0].tolist() == [0.6]
    q = p.copy()
    q[0, 6], q[0, 12] = 0.0, (100.0, 200.0, 0.8)  # the right hip alone: towards the left shoulder
    c = candidates_from_detections((ViewDetections(poses=q),), shoulder_joints=(3, 9), hip_shoulder_ratio=0.5)
    assert c.xy[0].tolist() == [[115.0, 200.0]]
    q[0, 9, 2] = 0.0  # one shoulder missing: no estimate
    assert candidates_from_detections((ViewDetections(poses=q),), shoulder_joints=(3, 9)).num_nodes == (0,)
    r = p.copy()
    r[0, 2] = (1.0, 2.0, 0.7)  # a detected root is kept as it is
    c = candidates_from_detections((ViewDetections(poses=r),), shoulder_joints=(3, 9))
    assert c.xy[0].tolist() == [[1.0, 2.0]]


def test_single_hip_root_estimate_is_near_the_projected_mid_hip(data_root):
    """Oracle: Panoptic GT people seen by a ring rig; the estimate from one hip + shoulders lies much
    nearer the true projected mid-hip than the lone hip does."""
    from dispose.assignment.config import DetectionNodeConfig
    from dispose.assignment.inputs import SHOULDERS
    from dispose.data.skeletons import PANOPTIC15
    from dispose.data.synthetic import PoseBank
    from dispose.data.synthetic.rigs import ring_rig
    bank = PoseBank.from_panoptic(data_root)
    X = torch.tensor(np.array(bank.poses)[:, :, :3], dtype=torch.float64)  # (P, 15, 3) mm
    X = X - X[:, PANOPTIC15.root:PANOPTIC15.root + 1] * torch.tensor([1.0, 1.0, 0.0])  # roots at the centre
    cams = ring_rig(np.random.default_rng(0), 6)
    uv, depth = cams.project(X)  # (V, P, 15, 2)
    lh, rh = PANOPTIC15.index("l_hip"), PANOPTIC15.index("r_hip")
    ratio = DetectionNodeConfig().hip_shoulder_ratio
    est_err, hip_err = [], []
    for v in range(cams.num_views):
        poses = torch.cat([uv[v], torch.ones_like(uv[v][..., :1])], -1).numpy().copy()
        truth = poses[:, PANOPTIC15.root, :2].copy()
        for hidden, seen in ((rh, lh), (lh, rh)):
            q = poses.copy()
            q[:, PANOPTIC15.root, 2] = 0.0
            q[:, hidden, 2] = 0.0
            c = candidates_from_detections((ViewDetections(poses=q),), shoulder_joints=SHOULDERS,
                                           hip_shoulder_ratio=ratio)
            assert c.num_nodes == (len(q),)
            est_err.append(np.linalg.norm(c.xy[0].numpy() - truth, axis=-1))
            hip_err.append(np.linalg.norm(q[:, seen, :2] - truth, axis=-1))
    est_err, hip_err = np.concatenate(est_err), np.concatenate(hip_err)
    assert np.median(est_err) < 0.25 * np.median(hip_err)  # measured: 1.5 vs 10.0 px
    assert np.percentile(est_err, 90) < np.percentile(hip_err, 90)


def test_stage2_roots_use_the_single_hip_estimate_in_3d(data_root):
    """3D oracle: Panoptic GT people with the mid-hip and one hip removed get a root near the true mid-hip."""
    from dispose.data.skeletons import PANOPTIC15
    from dispose.data.synthetic import PoseBank
    from dispose.regression.model import roots_from_poses
    X = np.array(PoseBank.from_panoptic(data_root).poses)[:, :, :3]
    valid = np.ones(X.shape[:2], bool)
    valid[:, PANOPTIC15.root] = False
    valid[::2, PANOPTIC15.index("l_hip")] = False
    valid[1::2, PANOPTIC15.index("r_hip")] = False
    roots, ok = roots_from_poses(X, valid)
    assert ok.all()
    err = np.linalg.norm(roots - X[:, PANOPTIC15.root], axis=-1)
    assert np.median(err) < 25.0  # mm; the lone hip is ~100 mm away
    valid[:, PANOPTIC15.index("l_shoulder")] = False  # without both shoulders: no root, as before
    assert not roots_from_poses(X, valid)[1].any()
