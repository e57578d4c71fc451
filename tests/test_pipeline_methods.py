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
