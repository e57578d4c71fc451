"""Tests for dispose.evaluation.pose_metrics: hand-computed cases and a slow-loop oracle."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.errors import DisposeInputError
from dispose.evaluation.pose_metrics import (DetectionEvalConfig, PoseEvaluator, average_precision,
                                             distinct_recall, greedy_true_positives, matched_mean_distance,
                                             pose_distance_matrix)

EPS = 1e-5


# ----------------------------------------------------------------------------- slow reference (VoxelPose loop)
def loop_ap(records: list[dict], total_gt: int, threshold: float) -> tuple[float, float]:
    records = sorted(records, key=lambda k: k["score"], reverse=True)  # Python sort is stable
    n = len(records)
    tp, fp, used = np.zeros(n), np.zeros(n), []
    for i, item in enumerate(records):
        if item["d"] < threshold and item["gt_id"] not in used:
            tp[i] = 1
            used.append(item["gt_id"])
        else:
            fp[i] = 1
    tp, fp = np.cumsum(tp), np.cumsum(fp)
    recall = tp / (total_gt + EPS)
    precision = tp / (tp + fp + EPS)
    for k in range(n - 2, -1, -1):
        precision[k] = max(precision[k], precision[k + 1])
    precision = np.concatenate(([0], precision, [0]))
    recall = np.concatenate(([0], recall, [1]))
    index = np.where(recall[1:] != recall[:-1])[0]
    return float(np.sum((recall[index + 1] - recall[index]) * precision[index + 1])), float(recall[-2])


def loop_mpjpe(records: list[dict], threshold: float = 500) -> float:
    records = sorted(records, key=lambda k: k["score"], reverse=True)
    used, ds = [], []
    for item in records:
        if item["d"] < threshold and item["gt_id"] not in used:
            ds.append(item["d"])
            used.append(item["gt_id"])
    return float(np.mean(ds)) if ds else math.inf


def loop_records(frames) -> tuple[list[dict], int]:
    """Per-frame nearest-GT records, written as plain loops."""
    records, total_gt = [], 0
    for pred, scores, gt, vis in frames:
        if len(gt) == 0:
            continue
        for p, s in zip(pred, scores):
            if s <= 0:
                continue
            best, best_g = math.inf, None
            for g in range(len(gt)):
                errs = [np.linalg.norm(p[j] - gt[g, j]) for j in range(gt.shape[1]) if vis[g, j]]
                d = float(np.mean(errs)) if errs else math.inf
                if d < best:
                    best, best_g = d, g
            if best_g is not None:
                records.append({"d": best, "score": float(s), "gt_id": total_gt + best_g})
        total_gt += len(gt)
    return records, total_gt


def shifted(gt: np.ndarray, dx: float) -> np.ndarray:
    out = gt.copy()
    out[..., 0] += dx
    return out


# ----------------------------------------------------------------------------- hand-computed AP
def test_ap_hand_computed_tp_fp_tp():
    # sorted: TP (gt 0), FP (d too big), TP (gt 1); N_gt = 3
    res = average_precision([10.0, 80.0, 20.0], [0.9, 0.8, 0.7], [0, 2, 1], num_gt=3, threshold=25)
    a = 1 / (3 + EPS)
    p_first = 1 / (1 + EPS)
    p_third = 2 / (3 + EPS)  # running max from the end lifts the FP's precision to this
    assert res.ap == pytest.approx(a * p_first + a * p_third, abs=1e-12)
    assert res.recall == pytest.approx(2 / (3 + EPS), abs=1e-12)


def test_ap_ties_are_stable():
    # equal scores: record order decides; FP first then TP gives half the AP of TP first
    fp_first = average_precision([100.0, 10.0], [0.5, 0.5], [0, 1], num_gt=2, threshold=25)
    tp_first = average_precision([10.0, 100.0], [0.5, 0.5], [1, 0], num_gt=2, threshold=25)
    assert fp_first.ap == pytest.approx((1 / (2 + EPS)) * (1 / (2 + EPS)), abs=1e-12)
    assert tp_first.ap == pytest.approx((1 / (2 + EPS)) * (1 / (1 + EPS)), abs=1e-12)
    # the first of two tied records on the same GT is the TP, even if the second is closer
    assert matched_mean_distance([20.0, 5.0], [0.5, 0.5], [0, 0]) == 20.0
    assert matched_mean_distance([5.0, 20.0], [0.5, 0.5], [0, 0]) == 5.0
    assert greedy_true_positives([20.0, 5.0], [0.5, 0.5], [0, 0], 25).tolist() == [True, False]


def test_record_beyond_threshold_does_not_use_its_gt():
    # high-score record at d >= t is an FP and leaves GT 0 free for the next record
    tp = greedy_true_positives([30.0, 10.0], [0.9, 0.8], [0, 0], threshold=25)
    assert tp.tolist() == [False, True]


def test_strict_threshold_boundary():
    assert average_precision([25.0], [1.0], [0], 1, 25).recall == 0.0
    assert average_precision([25.0], [1.0], [0], 1, 25.000001).recall == pytest.approx(1 / (1 + EPS))
    assert distinct_recall([500.0, 499.9], [0, 1], 2, 500) == 0.5


def test_empty_pool_and_no_gt():
    assert tuple(average_precision([], [], [], 4, 25)) == (0.0, 0.0)
    assert all(math.isnan(x) for x in average_precision([], [], [], 0, 25))
    with pytest.raises(DisposeInputError):
        average_precision([1.0], [1.0], [0], 0, 25)
    with pytest.raises(DisposeInputError):
        average_precision([1.0, 2.0], [1.0], [0], 1, 25)
    assert matched_mean_distance([600.0], [1.0], [0]) == math.inf


@pytest.mark.parametrize("threshold", [25, 50, 75, 100, 125, 150, 500])
def test_ap_matches_loop_on_random_pools(threshold):
    rng = np.random.default_rng(threshold)
    for _ in range(30):
        n = int(rng.integers(0, 40))
        num_gt = int(rng.integers(1, 15))
        d = rng.uniform(0, 200, n)
        scores = np.round(rng.uniform(0, 1, n), 1)  # many ties
        ids = rng.integers(0, num_gt, n)
        records = [{"d": a, "score": b, "gt_id": int(c)} for a, b, c in zip(d, scores, ids)]
        ref_ap, ref_rec = loop_ap(records, num_gt, threshold)
        res = average_precision(d, scores, ids, num_gt, threshold)
        assert res.ap == pytest.approx(ref_ap, abs=1e-12)
        assert res.recall == pytest.approx(ref_rec, abs=1e-12)
        assert matched_mean_distance(d, scores, ids, threshold) == pytest.approx(loop_mpjpe(records, threshold))


# ----------------------------------------------------------------------------- evaluator
def _gt_pair():
    gt = np.zeros((2, 15, 3))
    gt[1, :, 0] = 100.0  # GT B is 100 mm from GT A along x, every joint
    return gt, np.ones((2, 15), bool)


def test_claimed_nearest_gt_is_fp_never_reassigned():
    gt, vis = _gt_pair()
    pred = np.stack([gt[0], shifted(gt[0], 40.0)])  # second: 40 mm from A, 60 mm from B
    ev = PoseEvaluator()
    ev.add_frame(pred, [0.9, 0.8], gt, vis)
    r = ev.result()
    assert r.num_gt == 2 and r.num_pred == 2
    # at 75 mm the second prediction would reach B (60 mm), but its nearest GT is A, already claimed
    assert r.recall[75] == pytest.approx(1 / (2 + EPS))
    assert r.recall500 == 0.5
    assert r.mpjpe == 0.0


def test_frames_without_predictions_count_their_gt_and_frames_without_gt_are_skipped():
    gt = np.zeros((1, 15, 3))
    ev = PoseEvaluator()
    ev.add_frame(gt.copy(), [0.9], gt)  # perfect
    ev.add_frame(np.zeros((0, 15, 3)), np.zeros(0), gt)  # missed person
    ev.add_frame(np.zeros((3, 15, 3)), [0.99, 0.98, 0.97], np.zeros((0, 15, 3)))  # no GT: never counted
    r = ev.result()
    assert (r.num_gt, r.num_pred) == (2, 1)
    assert r.ap[25] == pytest.approx((1 / (2 + EPS)) * (1 / (1 + EPS)))
    assert r.recall500 == 0.5
    assert r.map == pytest.approx(r.ap[25])


def test_score_threshold_and_validity_flag():
    gt = np.zeros((1, 15, 3))
    ev = PoseEvaluator()
    ev.add_frame(np.stack([gt[0], gt[0], gt[0]]), [0.0, -1.0, 0.5], gt, pred_valid=[True, True, False])
    r = ev.result()
    assert r.num_pred == 0 and r.recall500 == 0.0 and r.mpjpe == math.inf
    ev = PoseEvaluator(DetectionEvalConfig(score_threshold=0.3))
    ev.add_frame(np.stack([gt[0], gt[0]]), [0.3, 0.31], gt)
    assert ev.result().num_pred == 1


def test_mpjpe_uses_only_visible_gt_joints():
    gt = np.zeros((1, 15, 3))
    vis = np.zeros((1, 15), bool)
    vis[0, :5] = True
    gt[0, 5:] = np.nan  # invisible joints may be missing
    pred = np.zeros((1, 15, 3))
    pred[0, :5, 2] = 30.0
    pred[0, 5:, 2] = 5000.0  # huge error on invisible joints: ignored
    assert pose_distance_matrix(pred, gt, vis)[0, 0] == pytest.approx(30.0)
    ev = PoseEvaluator()
    ev.add_frame(pred, [1.0], gt, vis)
    r = ev.result()
    assert r.mpjpe == pytest.approx(30.0) and r.ap[25] == 0.0 and r.ap[50] > 0.99


def test_boundary_distance_through_evaluator():
    gt = np.zeros((1, 15, 3))
    ev = PoseEvaluator()
    ev.add_frame(shifted(gt, 25.0), [1.0], gt)  # every joint exactly 25 mm off
    r = ev.result()
    assert r.ap[25] == 0.0 and r.recall[25] == 0.0
    assert r.ap[50] == pytest.approx(1 / (1 + EPS) ** 2)
    assert r.mpjpe == 25.0


def test_evaluator_matches_loop_reference_on_random_frames():
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(25):
        p = int(rng.integers(0, 4))
        k = int(rng.integers(0, 6))
        gt = rng.uniform(-1000, 1000, (p, 15, 3))
        vis = rng.uniform(size=(p, 15)) > 0.2
        src = gt[rng.integers(0, p, k)] if p else rng.uniform(-1000, 1000, (k, 15, 3))
        pred = src + rng.normal(0, 40, (k, 15, 3))
        scores = np.round(rng.uniform(-0.2, 1, k), 1)
        frames.append((pred, scores, gt, vis))
    ev = PoseEvaluator()
    for f in frames:
        ev.add_frame(*f)
    r = ev.result()
    records, total_gt = loop_records(frames)
    assert r.num_gt == total_gt and r.num_pred == len(records)
    for t in (25, 50, 75, 100, 125, 150):
        ref = loop_ap(records, total_gt, t)
        assert r.ap[t] == pytest.approx(ref[0], abs=1e-12)
        assert r.recall[t] == pytest.approx(ref[1], abs=1e-12)
    assert r.mpjpe == pytest.approx(loop_mpjpe(records))
    assert r.recall500 == pytest.approx(len({x["gt_id"] for x in records if x["d"] < 500}) / total_gt)
    assert r.map == pytest.approx(np.mean([r.ap[t] for t in (25, 50, 75, 100, 125, 150)]))


def test_bad_input_and_json():
    ev = PoseEvaluator()
    gt = np.zeros((1, 15, 3))
    with pytest.raises(DisposeInputError):
        ev.add_frame(np.zeros((2, 14, 3)), [1, 1], gt)
    with pytest.raises(DisposeInputError):
        ev.add_frame(np.full((1, 15, 3), np.nan), [1.0], gt)
    with pytest.raises(DisposeInputError):
        ev.add_frame(np.zeros((1, 15, 3)), [1.0, 2.0], gt)
    empty = PoseEvaluator().result()
    assert math.isnan(empty.map) and empty.num_gt == 0
    ev.add_frame(gt + 1.0, [1.0], gt)
    text = json.dumps(ev.result().to_json_dict(), allow_nan=False)
    assert '"25"' in text
    assert json.dumps(PoseEvaluator().result().to_json_dict(), allow_nan=False)


# ----------------------------------------------------------------------------- properties
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 300), st.floats(0.01, 1), st.integers(0, 5)), max_size=25),
       st.integers(6, 10), st.randoms(use_true_random=False))
def test_ap_properties(records, num_gt, rnd):
    d, s, ids = (np.array(x, dtype=float) for x in zip(*records)) if records else (np.zeros(0),) * 3
    prev_recall = 0.0
    for t in (25, 50, 75, 100, 125, 150, 500):
        res = average_precision(d, s, ids, num_gt, t)
        assert 0.0 <= res.ap <= res.recall + 1e-12 <= 1.0 + 1e-12  # AP = sum(dr * p) <= final recall
        assert res.recall >= prev_recall  # TPs = distinct GT ids with d < t: monotone in t
        prev_recall = res.recall
    # permuting records whose scores are all distinct changes nothing
    if len(set(s.tolist())) == len(s):
        perm = np.array(rnd.sample(range(len(s)), len(s)), dtype=int)
        a = average_precision(d, s, ids, num_gt, 75)
        b = average_precision(d[perm], s[perm], ids[perm], num_gt, 75)
        assert a.ap == pytest.approx(b.ap, abs=1e-12) and a.recall == b.recall


def test_ground_truth_in_metres_warns():
    import warnings
    from dispose.evaluation.pose_metrics import PoseEvaluator
    rng = np.random.default_rng(0)
    gt_mm = rng.normal(0.0, 300.0, (2, 15, 3)) + np.array([0.0, 0.0, 1000.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PoseEvaluator().add_frame(gt_mm, np.ones(2), gt_mm)  # millimetres: quiet
    with pytest.warns(UserWarning, match="poses in metres"):
        PoseEvaluator().add_frame(gt_mm, np.ones(2), gt_mm / 1000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PoseEvaluator().add_frame(np.zeros((1, 15, 3)), np.ones(1), np.zeros((1, 15, 3)))  # degenerate: no hint
