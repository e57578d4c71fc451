"""Tests of single-view joint completion (dispose.solvers.completion) and of
dispose.solvers.pose_triangulation.drop_outlier_views."""
from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.solvers.anatomy import PANOPTIC15_BONES
from dispose.assignment.types import Association
from dispose.solvers.completion import CompletionConfig, complete_single_view_joints
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, _masked_median, drop_outlier_views)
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
