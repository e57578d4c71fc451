"""Tests for dispose.evaluation.pcp: hand-built bodies with known part errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import panoptic15_to_14
from dispose.evaluation.pcp import (BONE_GROUPS, PCP_PARTS, DualPcpEvaluator, PcpConfig, PcpEvaluator,
                                    correct_parts)

# 14-joint GT body, mm: legs 400 mm segments, torso mid-hip (0,0,800) -> bottom-head (0,0,1500)
GT14 = np.array([
    [-100, 0, 0], [-100, 0, 400], [-100, 0, 800], [100, 0, 800], [100, 0, 400], [100, 0, 0],
    [-300, 0, 1000], [-250, 0, 1200], [-200, 0, 1400], [200, 0, 1400], [250, 0, 1200], [300, 0, 1000],
    [0, 0, 1500], [0, 0, 1700]], dtype=np.float64)


def _moved(joint: int, dx: float, base: np.ndarray = GT14) -> np.ndarray:
    out = base.copy()
    out[joint, 0] += dx
    return out


def test_part_error_at_half_length_boundary():
    # R-ankle moved by d: only part 0 (R lower leg, length 400) changes; mean endpoint error = d / 2
    assert correct_parts(_moved(0, 400.0), GT14).tolist() == [True] * 10  # 200 <= 0.5 * 400
    just_above = correct_parts(_moved(0, 400.5), GT14)
    assert just_above.tolist() == [False] + [True] * 9
    # torso uses the hip midpoint: moving both hips by 700 -> start error 700, mean 350 = 0.5 * 700
    both = GT14.copy()
    both[[2, 3], 0] += 700.0
    torso = correct_parts(both, GT14)[9]
    assert torso
    both[[2, 3], 0] += 1.0
    assert not correct_parts(both, GT14)[9]


def test_actor_pcp_nearest_prediction_and_empty_frames():
    ev = PcpEvaluator(dataset="campus")
    gt = np.stack([GT14, GT14 + [2000, 0, 0]])
    # frame 1: one prediction (perfect for actor 0) serves both actors (no one-to-one)
    ev.add_frame(GT14[None], gt, [0, 1])
    # frame 2: actor 0 gets a prediction with a wrong R lower leg; a far prediction is never chosen
    ev.add_frame(np.stack([_moved(0, 1000.0), GT14 + [5000, 0, 0]]), gt[:1], [0])
    # frame 3: no predictions -> every part of every actor wrong
    ev.add_frame(np.zeros((0, 14, 3)), gt, [0, 1])
    r = ev.result()
    assert r.num_instances == {0: 3, 1: 2}
    assert r.actor_pcp[0] == pytest.approx((10 + 9 + 0) / 30)
    assert r.actor_pcp[1] == 0.0  # frame 1 used a prediction 2 m away, frame 3 had none
    assert r.average == pytest.approx((r.actor_pcp[0] + r.actor_pcp[1]) / 2)  # actor id 2 never seen
    assert r.part_pcp[0][0] == pytest.approx(1 / 3) and r.part_pcp[0][1] == pytest.approx(2 / 3)
    # recall: actor 0 matched in frames 1 and 2 (MPJPE 1000/14 < 500); actor 1 never (2000 mm); 5 instances
    assert r.recall500 == pytest.approx(2 / 5)


def test_actor4_reported_but_not_averaged_and_bone_groups():
    ev = PcpEvaluator(num_actors_in_average=3, dataset="shelf")
    gt = np.stack([GT14 + [i * 3000, 0, 0] for i in range(4)])
    preds = np.stack([GT14, _moved(6, 1000.0, GT14 + [3000, 0, 0]), GT14 + [6000, 0, 0]])  # actor 3: none near
    ev.add_frame(preds, gt, [0, 1, 2, 3])
    r = ev.result()
    assert r.actor_ids == (0, 1, 2, 3)
    assert r.actor_pcp == pytest.approx({0: 1.0, 1: 0.9, 2: 1.0, 3: 0.0})
    assert r.average == pytest.approx((1.0 + 0.9 + 1.0) / 3)
    assert r.recall500 == 1.0 and r.recall500_all_actors == pytest.approx(3 / 4)
    groups = dict(BONE_GROUPS)
    assert list(r.bone_group_pcp) == [name for name, _ in BONE_GROUPS]
    assert PCP_PARTS[4] == "r_lower_arm" and 4 in groups["Lower arms"]
    assert r.bone_group_pcp["Lower arms"] == pytest.approx((1.0 + 0.5 + 1.0) / 3)
    assert r.bone_group_pcp["Head"] == 1.0
    assert json.dumps(r.to_json_dict(), allow_nan=False)


def _p15_for(gt14: np.ndarray, nose_offset=(0.0, 200.0, 20.0)) -> np.ndarray:
    """A Panoptic-15 pose whose limbs equal ``gt14``'s; neck under the bottom-head, nose in front."""
    p15 = np.zeros((15, 3))
    p15[[14, 13, 12, 6, 7, 8, 11, 10, 9, 3, 4, 5]] = gt14[:12]
    p15[2] = (gt14[2] + gt14[3]) / 2
    p15[0] = gt14[12] - [0, 0, 50]
    p15[1] = p15[0] + nose_offset
    return p15


def test_head_conventions_differ_on_the_head_only():
    p15 = _p15_for(GT14)
    # GT head = the release head of actor 0 (nearly vertical: w = 10)
    gt = panoptic15_to_14(p15, "shelf", "dispose_release", actor_ids=0)
    both = DualPcpEvaluator(dataset="shelf", config=PcpConfig(release_shelf_zero_top_head_match=False))
    both.add_frame(p15[None], gt[None], [0])
    res = both.result()
    assert res.dispose_release.actor_pcp[0] == 1.0
    # the same GT labelled actor 3 (w = 0, head along the near-horizontal face): head part now wrong
    ev = PcpEvaluator(head_convention="dispose_release", dataset="shelf")
    ev.add_frame(p15[None], gt[None], [3])
    assert ev.result().part_pcp[3][8] == 0.0 and sum(ev.result().part_pcp[3]) == 9
    # the VoxelPose conversion puts bottom/top elsewhere; limbs are identical in both conventions
    vp = panoptic15_to_14(p15, "shelf", "voxelpose")
    assert np.allclose(vp[:12], gt[:12]) and not np.allclose(vp[12:], gt[12:])
    assert json.dumps(res.to_json_dict(), allow_nan=False)


def test_release_zero_top_head_quirk_only_changes_recall():
    far = GT14 + [10000, 0, 0]  # 10 m from the origin
    p15 = _p15_for(far)
    gt = panoptic15_to_14(p15, "shelf", "dispose_release", actor_ids=1)[None]
    wrong = p15 + [0, 3000, 0]
    quirk = PcpEvaluator(head_convention="dispose_release", dataset="shelf")
    clean = PcpEvaluator(head_convention="dispose_release", dataset="shelf",
                         config=PcpConfig(release_shelf_zero_top_head_match=False))
    for ev in (quirk, clean):
        ev.add_frame(np.stack([wrong, p15]), gt, [1])
    q, c = quirk.result(), clean.result()
    assert q.actor_pcp[1] == c.actor_pcp[1] == 1.0  # same prediction chosen
    assert c.recall500 == 1.0
    assert q.recall500 == 0.0  # |top-head| / 14 = ~10 m / 14 > 500 mm with the top-head at the origin


def test_coco_and_14_joint_inputs_and_validity():
    ev = PcpEvaluator(dataset="campus")
    ev.add_frame(np.stack([GT14, GT14 + 9000]), GT14[None], [0], pred_valid=[False, True])
    assert ev.result().actor_pcp[0] == 0.0
    coco = np.zeros((1, 17, 3))
    ev = PcpEvaluator(dataset="campus")
    ev.add_frame(coco, GT14[None], [0])
    assert 0.0 <= ev.result().actor_pcp[0] <= 1.0
    with pytest.raises(DisposeInputError):
        PcpEvaluator(head_convention="dispose_release").add_frame(coco, GT14[None], [0])


def test_bad_input():
    ev = PcpEvaluator()
    with pytest.raises(DisposeInputError, match="gt_ids"):
        ev.add_frame(GT14[None], np.stack([GT14, GT14]), [0, 0])
    with pytest.raises(DisposeInputError):
        ev.add_frame(np.zeros((1, 16, 3)), GT14[None], [0])
    with pytest.raises(DisposeInputError):
        ev.add_frame(GT14[None], GT14[None] * np.nan, [0])
    with pytest.raises(DisposeInputError):
        PcpEvaluator(head_convention="nope")
    assert math.isnan(PcpEvaluator().result().average)
