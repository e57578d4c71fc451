"""Tests of the training-free pipeline steps (dispose.pipeline.methods)."""
from __future__ import annotations

import numpy as np
import torch

from dispose.data.frames import ViewDetections
from dispose.pipeline.methods import PipelineConfig, poses_from_association
from dispose.pipeline.output import impute_missing_joints
from dispose.assignment.types import Association
from solvers_scene import make_views, random_people


def test_pipeline_completes_single_view_joint_and_keeps_faces(ring_cameras, rng):
    people = random_people(rng, 1, joint_noise_mm=0.0)
    views = list(make_views(ring_cameras, people, rng, noise_px=0.0, shuffle=False))
    for v in range(1, 5):  # the left wrist is seen in view 0 only
        poses = views[v].poses.copy()
        poses[0, 5] = 0.0
        views[v] = ViewDetections(poses=poses, face=np.zeros((1, 5, 3)))
    views[0] = ViewDetections(poses=views[0].poses, face=np.zeros((1, 5, 3)))
    assoc = Association(edges=torch.zeros((1, 5), dtype=torch.long), scores=torch.ones(1, dtype=torch.float64),
                        method="t")
    pred = poses_from_association(ring_cameras, tuple(views), assoc, PipelineConfig(), 0)
    assert not pred.valid[0, 5] and pred.valid[0].sum() == 14  # still not "triangulated"
    imputed = impute_missing_joints(people, pred.valid)
    # the completion is on the view-0 ray, much nearer the truth than the mean-pose imputation
    assert np.linalg.norm(pred.poses[0, 5] - people[0, 5]) < np.linalg.norm(imputed[0, 5] - people[0, 5])
    uv, _ = ring_cameras.project(torch.as_tensor(pred.poses[0, 5][None]))
    np.testing.assert_allclose(uv[0, 0].numpy(), views[0].poses[0, 5, :2], atol=1e-3)
    assert pred.face is not None and pred.face.shape == (1, 5, 3) and not pred.face_valid.any()


def test_compose_gives_a_person_the_views_where_its_hips_are_hidden(ring_cameras, rng):
    from dataclasses import replace
    from dispose.data.frames import Frame
    from dispose.pipeline.methods import make_method
    people = random_people(rng, 2)
    views = list(make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False))
    for v in (1, 3):  # person 0's hips (and mid-hip) are hidden in views 1 and 3: no root there
        poses = views[v].poses.copy()
        poses[0, [2, 6, 12], 2] = 0.0
        views[v] = ViewDetections(poses=poses)
    frame = Frame(index=0, cameras=ring_cameras, views=tuple(views))
    on = make_method("compose")(frame)
    off = make_method("compose", replace(PipelineConfig(), attach_unassociated=False))(frame)
    person0 = lambda pred: int(np.argmin(np.linalg.norm(pred.poses[:, 0] - people[0, 0], axis=-1)))  # noqa: E731
    assert (off.edges[person0(off)][[1, 3]] == -1).all()  # the root-based association cannot place them
    assert on.edges[person0(on)].tolist() == [0, 0, 0, 0, 0] and (on.edges >= 0).all()
    err = lambda pred: np.linalg.norm(pred.poses[person0(pred)] - people[0], axis=-1)[pred.valid[person0(pred)]]  # noqa: E731
    assert err(on).mean() < err(off).mean()
