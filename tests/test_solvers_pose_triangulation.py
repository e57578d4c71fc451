"""Tests of person triangulation from an association (dispose.solvers.pose_triangulation)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.data.frames import ViewDetections
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate
from dispose.assignment.types import Association
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, gather_person_detections,
                                                retriangulate_without_worst_view, triangulate_people)
from solvers_scene import make_views, random_people


def _oracle_association(views) -> Association:
    """Ground-truth association from the views' person_ids."""
    P = max(int(v.person_ids.max()) for v in views if len(v.person_ids)) + 1
    edges = torch.full((P, len(views)), -1, dtype=torch.long)
    for v, det in enumerate(views):
        for i, p in enumerate(det.person_ids):
            edges[p, v] = i
    return Association(edges=edges, scores=torch.ones(P, dtype=torch.float64), method="oracle")


def _distorted(ring_cameras: Cameras) -> Cameras:
    c = ring_cameras
    return Cameras.create(c.K, c.R, c.t, torch.tensor([[-0.15, 0.03, 5e-4, 0.0, 0.0]] * 5), c.image_size)


def test_noise_free_recovery_is_exact_with_distortion(ring_cameras, rng):
    cams = _distorted(ring_cameras)
    people = random_people(rng, 3)
    views = make_views(cams, people, rng, noise_px=0.0, hidden={4: [1]})
    tri = triangulate_people(cams, views, _oracle_association(views))
    np.testing.assert_allclose(tri.poses, people, atol=1e-5)
    assert tri.valid.all() and np.allclose(tri.joint_conf, 0.9)
    assert (tri.num_views[1] == 4).all() and (tri.num_views[[0, 2]] == 5).all()
    assert tri.reproj_error.max() < 1e-6


def test_vectorised_equals_per_joint_loop(ring_cameras, rng):
    people = random_people(rng, 2)
    views = list(make_views(ring_cameras, people, rng, noise_px=3.0))
    scores = rng.uniform(0.35, 1.0, size=views[0].poses.shape[:2])
    views[0] = ViewDetections(poses=np.concatenate([views[0].poses[..., :2], scores[..., None]], -1),
                              person_ids=views[0].person_ids)
    assoc = _oracle_association(views)
    cfg = PoseTriangulationConfig(dropout_threshold_px=1e9)
    tri = triangulate_people(ring_cameras, views, assoc, cfg)
    det = gather_person_detections(views, assoc)
    for p in range(2):
        for j in range(15):
            ref = triangulate(ring_cameras, torch.as_tensor(det[:, p, j, :2]), torch.as_tensor(det[:, p, j, 2]))
            np.testing.assert_allclose(tri.poses[p, j], ref.points.numpy(), atol=1e-6)
            assert tri.joint_conf[p, j] == pytest.approx(det[:, p, j, 2].mean())


def test_outlier_view_is_dropped(ring_cameras, rng):
    people = random_people(rng, 1)
    views = list(make_views(ring_cameras, people, rng, noise_px=0.0))
    bad = views[3].poses.copy()
    bad[0, 5, :2] += (60.0, -40.0)  # left wrist far off in view 3
    views[3] = ViewDetections(poses=bad, person_ids=views[3].person_ids)
    assoc = _oracle_association(views)
    tri = triangulate_people(ring_cameras, views, assoc)
    assert np.linalg.norm(tri.poses[0, 5] - people[0, 5]) < 1e-4
    assert tri.num_views[0, 5] == 4 and tri.weights[3, 0, 5] == 0 and tri.reproj_error[0, 5] < 1e-4
    assert (np.delete(tri.num_views[0], 5) == 5).all()
    no_drop = triangulate_people(ring_cameras, views, assoc, PoseTriangulationConfig(max_drops=0))
    assert np.linalg.norm(no_drop.poses[0, 5] - people[0, 5]) > 5.0


def test_two_views_are_never_dropped_and_one_view_is_invalid(ring_cameras, rng):
    people = random_people(rng, 1)
    views = list(make_views(ring_cameras, people, rng, noise_px=0.0, hidden={v: [0] for v in (2, 3, 4)}))
    p = views[1].poses.copy()
    p[0, 0, :2] += 50.0  # neck off in one of the two views
    p[0, 1, 2] = 0.1  # nose below the confidence threshold in view 1 -> only one view left
    views[1] = ViewDetections(poses=p, person_ids=views[1].person_ids)
    tri = triangulate_people(ring_cameras, views, _oracle_association(views))
    assert tri.valid[0, 0] and tri.num_views[0, 0] == 2 and tri.reproj_error[0, 0] > 1.0
    assert not tri.valid[0, 1] and np.all(tri.poses[0, 1] == 0) and tri.joint_conf[0, 1] == 0


def test_retriangulate_without_worst_view(ring_cameras, rng):
    people = random_people(rng, 1)
    views = list(make_views(ring_cameras, people, rng, noise_px=0.0))
    bad = views[1].poses.copy()
    bad[0, 4, :2] += 12.0  # below the 16 px dropout threshold: survives triangulate_people
    views[1] = ViewDetections(poses=bad, person_ids=views[1].person_ids)
    assoc = _oracle_association(views)
    tri = triangulate_people(ring_cameras, views, assoc)
    assert tri.num_views[0, 4] == 5
    joints = np.zeros((1, 15), dtype=bool)
    joints[0, 4] = True
    new = retriangulate_without_worst_view(ring_cameras, views, assoc, tri, joints)
    assert np.linalg.norm(new.poses[0, 4] - people[0, 4]) < 1e-4 and new.num_views[0, 4] == 4
    np.testing.assert_array_equal(np.delete(new.poses[0], 4, 0), np.delete(tri.poses[0], 4, 0))


def test_empty_association_and_bad_input(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 1), rng)
    tri = triangulate_people(ring_cameras, views, Association.empty(5, "none"))
    assert tri.poses.shape == (0, 15, 3) and tri.num_people == 0
    with pytest.raises(DisposeInputError, match="views"):
        triangulate_people(ring_cameras, views, Association.empty(4, "none"))
    wrong = Association(edges=torch.tensor([[3, 0, 0, 0, 0]]), scores=torch.ones(1), method="x")
    with pytest.raises(DisposeInputError, match="detection 3"):
        triangulate_people(ring_cameras, views, wrong)
