"""Tests of single-view joint completion (dispose.solvers.completion) and of
dispose.solvers.pose_triangulation.drop_outlier_views / attach_unassociated_detections."""
from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.solvers.anatomy import PANOPTIC15_BONES
from dispose.assignment.types import Association
from dispose.solvers.completion import CompletionConfig, complete_single_view_joints
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, _masked_median,
                                                attach_unassociated_detections, drop_outlier_views)
from solvers_scene import make_views, random_people
from ring_rigs import ring_cams

L_WRIST, L_ELBOW = 5, 4
FOREARM = next(b for b in PANOPTIC15_BONES if (b.a, b.b) == (L_ELBOW, L_WRIST))


def _person_with_forearm_length(rng, length):
    person = random_people(rng, 1, joint_noise_mm=0.0)
    d = person[0, L_WRIST] - person[0, L_ELBOW]
    person[0, L_WRIST] = person[0, L_ELBOW] + d / np.linalg.norm(d) * length
    return person


def test_wrist_seen_once_is_recovered_at_bone_length(ring_cameras, rng):
    people = _person_with_forearm_length(rng, FOREARM.mean_mm)
    views = make_views(ring_cameras, people, rng, noise_px=0.0, shuffle=False)
    det = np.stack([v.poses for v in views])[:, :, :, :]  # (V, 1, 15, 3)
    det[1:, 0, L_WRIST, 2] = 0.0  # the wrist is seen in view 0 only
    known = np.ones((1, 15), bool)
    known[0, L_WRIST] = False
    guess = people.copy()
    guess[0, L_WRIST] += 5.0  # a guess near the truth picks the right one of the two ray points
    poses, done = complete_single_view_joints(ring_cameras, det, np.where(known[..., None], people, 0), known, guess)
    assert done[0, L_WRIST] and done.sum() == 1
    np.testing.assert_allclose(poses[0, L_WRIST], people[0, L_WRIST], atol=1e-3)
    # disabled, or not eligible: untouched
    off, none = complete_single_view_joints(ring_cameras, det, people, known, guess, CompletionConfig(enabled=False))
    assert not none.any()
    _, none = complete_single_view_joints(ring_cameras, det, people, known, guess,
                                          eligible=np.zeros((1, 15), bool))
    assert not none.any()


@settings(max_examples=25, deadline=None)
@given(length=st.floats(100.0, 400.0), seed=st.integers(0, 10_000))
def test_completed_joint_lies_on_the_ray_within_bone_length(length, seed):
    rng = np.random.default_rng(seed)
    cams = ring_cams(5)
    people = _person_with_forearm_length(rng, length)
    det = np.stack([v.poses for v in make_views(cams, people, rng, noise_px=0.0, shuffle=False)])
    det[:4, 0, L_WRIST, 2] = 0.0  # seen in view 4 only
    known = np.ones((1, 15), bool)
    known[0, L_WRIST] = False
    poses, done = complete_single_view_joints(cams, det, people, known, people)
    assert done[0, L_WRIST]
    x = poses[0, L_WRIST]
    uv, _ = cams.project(torch.as_tensor(x[None]))
    np.testing.assert_allclose(uv[4, 0].numpy(), det[4, 0, L_WRIST, :2], atol=1e-4)  # on the view-4 ray
    # at bone length from the elbow, or the ray's closest point when the ray passes farther away
    c = cams.centers()[4].numpy()
    d = (x - c) / np.linalg.norm(x - c)
    e = people[0, L_ELBOW]
    ray_dist = np.linalg.norm((e - c) - ((e - c) @ d) * d)
    assert abs(np.linalg.norm(x - e) - max(FOREARM.mean_mm, ray_dist)) < 1e-6


def test_masked_median_matches_numpy(rng):
    x = rng.normal(size=(40, 9))
    m = rng.random((40, 9)) > 0.5
    ref = np.array([np.median(r[k]) if k.any() else 0.0 for r, k in zip(x, m)])
    np.testing.assert_allclose(_masked_median(x, m), ref)


def test_wrong_person_in_one_view_is_dropped(ring_cameras, rng):
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)
    edges = torch.tensor([[0, 0, 0, 0, 1], [1, 1, 1, 1, -1]])  # person 0 takes person 1's detection in view 4
    assoc = Association(edges=edges, scores=torch.ones(2, dtype=torch.float64), method="t")
    out = drop_outlier_views(ring_cameras, views, assoc)
    assert out.edges.tolist() == [[0, 0, 0, 0, -1], [1, 1, 1, 1, -1]]
    # a correct association is returned as is; so is any with the check off
    good = Association(edges=torch.tensor([[0] * 5, [1] * 5]), scores=torch.ones(2, dtype=torch.float64), method="t")
    assert drop_outlier_views(ring_cameras, views, good) is good
    assert drop_outlier_views(ring_cameras, views, assoc, PoseTriangulationConfig(view_outlier_px=0)) is assoc


def _assoc(edges) -> Association:
    return Association(edges=torch.tensor(edges), scores=torch.ones(len(edges), dtype=torch.float64), method="t")


def test_left_over_detections_join_the_person_they_match(ring_cameras, rng):
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)  # detection p of view v = person p
    # the solver left both people out of view 4 and person 1 out of view 3 (e.g. their hips were hidden there)
    assoc = _assoc([[0, 0, 0, 0, -1], [1, 1, 1, -1, -1]])
    out = attach_unassociated_detections(ring_cameras, views, assoc)
    assert out.edges.tolist() == [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]]  # each to its own person, one to one
    assert out.method == "t" and torch.equal(out.scores, assoc.scores)
    # nothing left over, or the step off: the association itself
    full = _assoc([[0] * 5, [1] * 5])
    assert attach_unassociated_detections(ring_cameras, views, full) is full
    assert attach_unassociated_detections(ring_cameras, views, assoc, PoseTriangulationConfig(view_outlier_px=0)) \
        is assoc


def test_a_detection_that_does_not_match_stays_out(ring_cameras, rng):
    people = random_people(rng, 2)
    views = list(make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False))
    # person 1 is not in the frame's association at all: its detections are no one's to take, and
    # person 0 (already seen in view 4's detection 0) takes nothing
    alone = _assoc([[0, 0, 0, 0, 0]])
    assert attach_unassociated_detections(ring_cameras, views, alone) is alone
    # a detection of person 0 shifted by 60 px in view 4 (beyond view_outlier_px = 32) is not attached,
    # and neither is one with fewer than view_outlier_min_joints confident joints
    shifted = views[4].poses.copy()
    shifted[0, :, 0] += 60.0
    views[4] = type(views[4])(poses=shifted, person_ids=views[4].person_ids)
    few = views[3].poses.copy()
    few[0, 2:, 2] = 0.1  # two joints above the 0.3 score threshold
    views[3] = type(views[3])(poses=few, person_ids=views[3].person_ids)
    assoc = _assoc([[0, 0, 0, -1, -1]])
    assert attach_unassociated_detections(ring_cameras, views, assoc) is assoc


def test_a_detection_as_near_to_another_person_is_not_attached(ring_cameras, rng):
    first = random_people(rng, 1)
    people = np.concatenate([first, first + np.array([80.0, 0.0, 0.0])])  # two overlapping people, 8 cm apart
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)  # detection p of view v = person p
    # person 0 took person 1's detection in view 4: its own detection there is left over, and matches
    # person 1's projection within view_outlier_px too, but person 0's (an other person) better
    assoc = _assoc([[0, 0, 0, 0, 1], [1, 1, 1, 1, -1]])
    lenient = attach_unassociated_detections(ring_cameras, views, assoc, PoseTriangulationConfig(attach_ambiguity_ratio=0))
    assert lenient.edges[1, 4] == 0  # without the test: attached to the wrong person
    assert attach_unassociated_detections(ring_cameras, views, assoc) is assoc
