"""Tests for dispose.evaluation.root_metrics."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dispose.errors import DisposeInputError
from dispose.evaluation.pose_metrics import PoseEvaluator
from dispose.evaluation.root_metrics import RootEvaluator, gt_roots_from_poses

EPS = 1e-5


def test_hand_computed_root_metrics():
    ev = RootEvaluator()
    gt = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    # frame 1: p0 20 mm from GT0; p1 nearer to GT0 (claimed) -> FP; p2 60 mm from GT1
    ev.add_frame([[0, 20.0, 0], [0, 0, 10.0], [1060.0, 0, 0]], [0.9, 0.8, 0.7], gt)
    # frame 2: nothing predicted for one GT root
    ev.add_frame(np.zeros((0, 3)), np.zeros(0), gt[:1])
    r = ev.result()
    assert (r.num_gt, r.num_pred) == (3, 3)
    n = 3 + EPS
    # t = 25: TP, FP, FP -> AP = (1/n) * 1/(1+eps)
    assert r.ap[25] == pytest.approx((1 / n) / (1 + EPS), abs=1e-12)
    # t = 75: TP, FP, TP -> precision envelope [1, 2/3, 2/3]
    assert r.ap[75] == pytest.approx((1 / n) / (1 + EPS) + (1 / n) * 2 / (3 + EPS), abs=1e-12)
    assert r.recall[75] == pytest.approx(2 / n)
    assert r.recall500 == pytest.approx(2 / 3)
    assert r.mde == pytest.approx((20.0 + 60.0) / 2)
    assert r.map == pytest.approx(np.mean(list(r.ap.values())))


def test_root_equals_pose_protocol_on_one_joint():
    rng = np.random.default_rng(1)
    root_ev, pose_ev = RootEvaluator(), PoseEvaluator()
    for _ in range(20):
        p, k = int(rng.integers(0, 4)), int(rng.integers(0, 5))
        gt = rng.uniform(-2000, 2000, (p, 3))
        pred = rng.uniform(-2000, 2000, (k, 3))
        scores = np.round(rng.uniform(-0.1, 1, k), 1)
        root_ev.add_frame(pred, scores, gt)
        pose_ev.add_frame(pred[:, None], scores, gt[:, None])
    a, b = root_ev.result(), pose_ev.result()
    assert a.ap == pytest.approx(b.ap) and a.recall == pytest.approx(b.recall)
    assert (a.mde, a.recall500, a.num_gt) == pytest.approx((b.mpjpe, b.recall500, b.num_gt))


def test_gt_valid_and_roots_from_poses():
    poses = np.zeros((3, 15, 3))
    poses[:, 6] = [[-100, 0, 900]] * 3
    poses[:, 12] = [[100, 0, 900]] * 3
    poses[:, 2] = [[0, 0, 1000]] * 3
    vis = np.ones((3, 15))
    vis[1, 2] = 0
    vis[2, [6, 12]] = 0
    roots, valid = gt_roots_from_poses(poses, vis)
    assert valid.tolist() == [True, False, True]
    assert roots[0].tolist() == [0, 0, 1000]
    hips, hips_valid = gt_roots_from_poses(poses, vis, root_joints=(6, 12))
    assert hips[0].tolist() == [0, 0, 900] and hips_valid.tolist() == [True, True, False]
    ev = RootEvaluator()
    ev.add_frame(roots[:1], [1.0], roots, valid)
    assert ev.result().num_gt == 2
    ev.add_frame(roots, [1, 1, 1], roots, np.zeros(3, bool))  # no valid GT: frame skipped
    assert ev.result().num_gt == 2 and ev.result().num_pred == 1


def test_bad_input_and_empty():
    ev = RootEvaluator()
    with pytest.raises(DisposeInputError):
        ev.add_frame(np.zeros((2, 2)), [1, 1], np.zeros((1, 3)))
    with pytest.raises(DisposeInputError):
        ev.add_frame([[np.nan, 0, 0]], [1.0], np.zeros((1, 3)))
    r = RootEvaluator().result()
    assert math.isnan(r.mde) and r.num_gt == 0
    assert json.dumps(r.to_json_dict(), allow_nan=False)
    ev.add_frame([[0, 0, 600.0]], [1.0], np.zeros((1, 3)))
    r = ev.result()
    assert r.mde == math.inf and r.to_json_dict()["mde"] is None
