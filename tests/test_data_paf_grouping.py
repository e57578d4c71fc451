"""Greedy PAF grouping: hand-made cases, invariants on random input, and the real Shelf BODY25 detections."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.data.body25 import read_body25
from dispose.data.calibration import read_voxelpose_calibration
from dispose.data.paf_grouping import PafGroupingConfig, group_body25, group_body25_panoptic15
from dispose.data.shelf import SHELF_TEST_FRAMES, read_actors_gt
from dispose.data.skeletons import BODY25, PANOPTIC15
from dispose.errors import DisposeInputError

J, L = BODY25.num_joints, len(BODY25.limbs)
SHELF_SIZE = (1032, 776)


def _two_people(swap_every_other: bool):
    """Two people; candidate index of person p at joint j is p, or (p + j) % 2 when swapping."""
    pos = lambda p, j: (100.0 + 300 * p + j, 50.0 + 10 * j)  # noqa: E731
    slot = (lambda p, j: (p + j) % 2) if swap_every_other else (lambda p, j: p)
    cands = []
    for j in range(J):
        c = np.zeros((2, 3))
        for p in range(2):
            c[slot(p, j)] = (*pos(p, j), 0.9)
        cands.append(c)
    pafs = []
    for a, b in BODY25.limbs:
        m = np.full((2, 2), 0.1)  # cross-person affinity: above threshold, but loses the greedy race
        for p in range(2):
            m[slot(p, a), slot(p, b)] = 0.8
        pafs.append(m)
    expected = np.array([[(*pos(p, j), 0.9) for j in range(J)] for p in range(2)])
    return cands, pafs, expected


@pytest.mark.parametrize("swap", [False, True])
def test_two_people_follow_the_pafs(swap):
    cands, pafs, expected = _two_people(swap)
    people = group_body25(cands, pafs)
    assert people.shape == (2, J, 3)
    order = np.argsort(people[:, 1, 0])  # sort by neck x
    np.testing.assert_allclose(people[order], expected)
    p15 = group_body25_panoptic15(cands, pafs)
    assert p15.shape == (2, PANOPTIC15.num_joints, 3)
    np.testing.assert_allclose(np.sort(p15[:, PANOPTIC15.root, 0]), np.sort(expected[:, 8, 0]))


def _empty_inputs():
    cands = [np.zeros((0, 3)) for _ in range(J)]
    return cands, [np.zeros((0, 0)) for _ in range(L)]


def _set(cands, pafs, joint_xy_score: dict, limb_scores: dict):
    for j, c in joint_xy_score.items():
        cands[j] = np.array([c], dtype=np.float64)
    for k, (a, b) in enumerate(BODY25.limbs):
        pafs[k] = np.full((len(cands[a]), len(cands[b])), limb_scores.get((a, b), 0.0))


def test_fragments_merge_into_one_person():
    # limb order: (1,8) first, then (9,10), then (8,9): two fragments {1,8}, {9,10} are merged by (8,9)
    cands, pafs = _empty_inputs()
    _set(cands, pafs, {1: (10, 10, 0.9), 8: (10, 50, 0.9), 9: (5, 50, 0.9), 10: (5, 80, 0.9)},
         {(1, 8): 0.7, (9, 10): 0.7, (8, 9): 0.7})
    people = group_body25(cands, pafs)
    assert people.shape == (1, J, 3)
    assert set(np.nonzero(people[0, :, 2])[0]) == {1, 8, 9, 10}


def test_small_or_weak_people_are_dropped():
    cands, pafs = _empty_inputs()
    _set(cands, pafs, {1: (10, 10, 0.9), 8: (10, 50, 0.9), 9: (5, 50, 0.9)}, {(1, 8): 0.7, (8, 9): 0.7})
    assert group_body25(cands, pafs).shape[0] == 0  # 3 joints < min_joints 4
    assert group_body25(cands, pafs, PafGroupingConfig(min_joints=3)).shape[0] == 1
    weak = [c * np.array([1, 1, 0.1]) for c in cands]
    _, low = _empty_inputs()
    for k in range(L):
        low[k] = pafs[k] * 0.1
    assert group_body25(weak, low, PafGroupingConfig(min_joints=3, paf_threshold=0.0)).shape[0] == 0
    # below the PAF threshold, the limb is not used at all
    assert group_body25(cands, [p * 0.05 for p in pafs], PafGroupingConfig(min_joints=2)).shape[0] == 0


def test_redundant_shoulder_ear_limb_does_not_start_a_person():
    cands, pafs = _empty_inputs()
    _set(cands, pafs, {2: (10, 10, 0.9), 17: (12, 0, 0.9)}, {(2, 17): 0.9})
    assert group_body25(cands, pafs, PafGroupingConfig(min_joints=2)).shape[0] == 0
    _set(cands, pafs, {1: (10, 20, 0.9), 2: (10, 10, 0.9), 17: (12, 0, 0.9)}, {(2, 17): 0.9, (1, 2): 0.9})
    people = group_body25(cands, pafs, PafGroupingConfig(min_joints=2))
    assert set(np.nonzero(people[0, :, 2])[0]) == {1, 2, 17}  # completes the person started by (1, 2)


def test_bad_inputs():
    cands, pafs = _empty_inputs()
    with pytest.raises(DisposeInputError, match="25 candidate arrays"):
        group_body25(cands[:24], pafs)
    cands[1] = np.zeros((2, 3))
    with pytest.raises(DisposeInputError, match="PAF 0"):
        group_body25(cands, pafs)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_invariants_on_random_input(seed):
    rng = np.random.default_rng(seed)
    cands = [np.column_stack([rng.uniform(0, 500, n), rng.uniform(0, 500, n), rng.uniform(0.05, 1, n)])
             for n in rng.integers(0, 4, size=J)]
    pafs = [rng.uniform(0, 1, (len(cands[a]), len(cands[b]))) for a, b in BODY25.limbs]
    cfg = PafGroupingConfig(min_joints=2, min_mean_score=0.0)
    people = group_body25(cands, pafs, cfg)
    for j in range(J):
        used = [tuple(p[j]) for p in people if p[j, 2] > 0]
        assert len(used) == len(set(used))  # a candidate belongs to one person at most
        known = {tuple(c) for c in cands[j]}
        assert all(u in known for u in used)  # outputs are candidates
    assert all((p[:, 2] > 0).sum() >= cfg.min_joints for p in people)


def test_real_shelf_grouping_finds_gt_people(data_root):
    """Most GT actors visible in a view have a grouped person whose mid-hip is within 40 px."""
    cams = read_voxelpose_calibration(data_root / "shelf" / "calibration_shelf.json", image_size=SHELF_SIZE)
    gts = read_actors_gt(data_root / "shelf" / "actorsGT.mat")
    seqs = [read_body25(data_root / "shelf" / "openpose_body25" / f"{v}.txt", SHELF_SIZE, 300) for v in range(5)]
    grouped_hits = raw_hits = total = 0
    for f in SHELF_TEST_FRAMES:
        gt = gts[f]
        if gt.num_people == 0:
            continue
        uv, depth = cams.project(torch.as_tensor(gt.poses[:, [2, 3]].mean(axis=1)))  # mid-hip (V, P, 2)
        seen = cams.inside_image(uv) & (depth > 0)
        for v, seq in enumerate(seqs):
            fr = seq.frame(f)
            hips = group_body25(fr.candidates, fr.pafs)[:, 8]
            hips = hips[hips[:, 2] > 0, :2]
            raw = fr.candidates[8][:, :2]
            for p in np.nonzero(seen[v].numpy())[0]:
                total += 1
                target = uv[v, p].numpy()
                grouped_hits += bool(len(hips)) and np.linalg.norm(hips - target, axis=1).min() < 40
                raw_hits += bool(len(raw)) and np.linalg.norm(raw - target, axis=1).min() < 40
    assert total > 2000
    # measured: 0.918 grouped, 0.918 for the raw mid-hip candidates (the upper bound)
    assert grouped_hits / total > 0.85
    assert grouped_hits >= raw_hits - 0.02 * total
