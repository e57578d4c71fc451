"""Tests of the ORACLE evaluation reference (dispose.evaluation.oracle) and its `oracle` method."""
from __future__ import annotations

import numpy as np
import pytest

from dispose.data.frames import Frame, GroundTruth, ViewDetections
from dispose.errors import DisposeInputError
from dispose.evaluation.oracle import OracleConfig, detection_gt_costs, oracle_association
from dispose.pipeline.methods import PipelineConfig, make_method
from solvers_scene import make_views, random_people


def _frame(ring_cameras, rng, people, views, joint_set="panoptic15"):
    gt = GroundTruth(poses=people, visible=np.ones(people.shape[:2], bool), ids=np.arange(len(people)),
                     joint_set=joint_set)
    return Frame(index=0, cameras=ring_cameras, views=views, gt=gt)


def test_association_recovers_true_identities(ring_cameras, rng):
    people = random_people(rng, 3)
    views = make_views(ring_cameras, people, rng, noise_px=2.0, hidden={1: [2]})
    assoc = oracle_association(_frame(ring_cameras, rng, people, views))
    for p, row in enumerate(assoc.edges.tolist()):
        for v, i in enumerate(row):
            if i < 0:
                assert v == 1 and p == 2
            else:
                assert views[v].person_ids[i] == p


def test_far_detection_is_left_out(ring_cameras, rng):
    people = random_people(rng, 2)
    views = list(make_views(ring_cameras, people, rng, noise_px=1.0))
    ghost = views[0].poses[:1].copy()
    ghost[..., :2] += 300.0  # a third, unannotated person in view 0
    views[0] = ViewDetections(poses=np.concatenate([views[0].poses, ghost]),
                              person_ids=np.append(views[0].person_ids, -1))
    frame = _frame(ring_cameras, rng, people, tuple(views))
    cost = detection_gt_costs(frame)[0]
    assert cost.shape == (3, 2) and cost[2].min() > OracleConfig().max_mean_px
    assert 2 not in oracle_association(frame).edges[:, 0].tolist()


def test_shelf14_gt_compares_the_limb_joints(ring_cameras, rng):
    from dispose.evaluation.joints14 import panoptic15_to_14
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=1.0)
    gt14 = panoptic15_to_14(people, "shelf")
    assoc = oracle_association(_frame(ring_cameras, rng, gt14, views, joint_set="shelf14"))
    assert assoc.num_people == 2 and (assoc.edges >= 0).all()


def test_oracle_method_is_plain_dlt_and_needs_gt(ring_cameras, rng):
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=0.0)
    method = make_method("oracle", PipelineConfig())
    pred = method(_frame(ring_cameras, rng, people, views))
    np.testing.assert_allclose(pred.poses, people, atol=1e-4)
    assert pred.valid.all()
    with pytest.raises(DisposeInputError, match="ground truth"):
        method(Frame(index=3, cameras=ring_cameras, views=views, gt=None))
