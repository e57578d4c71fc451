"""One person split by the association into copies that share cameras only through wrong detections
(dispose.pipeline.methods.poses_from_association): the view test drops those, and the copies, now
without a common camera, must be merged (found on the 31-camera Panoptic dome with 20 people)."""
from __future__ import annotations

import numpy as np
import torch

from dispose.assignment.types import Association
from dispose.data.frames import ViewDetections
from dispose.pipeline.methods import PipelineConfig, poses_from_association
from dispose.solvers.pose_triangulation import drop_unused_views, merge_split_people, triangulate_people
from ring_rigs import ring_cams
from solvers_scene import make_views, random_people

V = 9
SHIFTED_JOINTS = list(range(8))  # a wrong detection: 8 of its 15 joints far off, the rest on the person
SHIFT_PX = 120.0


def _split_scene(rng):
    """A person seen by 9 cameras, associated as three copies of views {0,1,2}, {3,4,5}, {6,7,8}, each also
    given a wrong detection (a second detection of that camera, most joints off) in a view of the next
    copy: every two copies share a camera. Returns (cams, views, association, true pose)."""
    cams = ring_cams(V)
    person = random_people(rng, 1)
    views = list(make_views(cams, person, rng, noise_px=1.0, shuffle=False))
    wrong_in = {0: 3, 1: 6, 2: 0}  # copy -> the view of its wrong detection
    for v in wrong_in.values():
        wrong = views[v].poses[0].copy()
        wrong[SHIFTED_JOINTS, 0] += SHIFT_PX
        views[v] = ViewDetections(poses=np.stack([views[v].poses[0], wrong]))
    edges = np.full((3, V), -1)
    for c in range(3):
        edges[c, 3 * c: 3 * c + 3] = 0
        edges[c, wrong_in[c]] = 1
    assoc = Association(edges=torch.as_tensor(edges, dtype=torch.long),
                        scores=torch.tensor([0.9, 0.8, 0.7], dtype=torch.float64), method="mvpose")
    return cams, tuple(views), assoc, person[0]


def test_scene_is_a_split_that_the_first_merge_cannot_see(rng):
    cams, views, assoc, _ = _split_scene(rng)
    cfg = PipelineConfig().triangulation
    tri = triangulate_people(cams, views, assoc, cfg)
    assert drop_unused_views(assoc, tri) is assoc  # the wrong detections' good joints are used
    assert merge_split_people(cams, views, assoc, cfg, tri) is assoc  # every two copies share a camera


def test_copies_left_without_a_common_camera_by_the_view_test_are_merged(rng):
    cams, views, assoc, truth = _split_scene(rng)
    pred = poses_from_association(cams, views, assoc, PipelineConfig(), 0)
    assert len(pred.poses) == 1  # was 3: the view test freed the wrong detections after the merge
    assert pred.edges[0].tolist() == [0] * V  # every camera's right detection, none of the wrong ones
    err = np.linalg.norm(pred.poses[0] - truth, axis=-1)[pred.valid[0]]
    assert pred.valid[0].all() and err.mean() < 20.0


def test_two_close_people_who_share_cameras_stay_two(rng):
    """Two real people 100 mm apart (closer than merge_split_mm) are both seen by every camera: not merged."""
    cams = ring_cams(V)
    a = random_people(rng, 1, joint_noise_mm=0.0)[0]
    people = np.stack([a, a + np.array([100.0, 0.0, 0.0])])
    views = make_views(cams, people, rng, noise_px=1.0, shuffle=False)
    assoc = Association(edges=torch.tensor([[0] * V, [1] * V]), scores=torch.tensor([0.9, 0.8], dtype=torch.float64),
                        method="mvpose")
    pred = poses_from_association(cams, views, assoc, PipelineConfig(), 0)
    assert len(pred.poses) == 2 and pred.edges.tolist() == [[0] * V, [1] * V]
