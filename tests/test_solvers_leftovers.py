"""Tests of the left-over association (dispose.solvers.leftovers) and its pipeline step."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.assignment.types import Association
from dispose.data.frames import Frame, ViewDetections
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.solvers.leftovers import associate_leftovers
from dispose.solvers.mvpose import MvPoseConfig
from ring_rigs import ring_cams
from solvers_scene import make_views, random_people

LOWER = [2, 6, 7, 8, 12, 13, 14]  # mid-hip, hips, knees, ankles
UPPER = [0, 1, 3, 4, 5, 9, 10, 11]


def _hide_lower_body(views, person: int, in_views):
    out = list(views)
    for v in in_views:
        poses = out[v].poses.copy()
        poses[person, LOWER, 2] = 0.0
        out[v] = ViewDetections(poses=poses)
    return tuple(out)


def _nearest(pred, pose):
    """Index of the predicted person whose upper body is nearest ``pose``'s, and that mean distance (mm)."""
    d = np.linalg.norm(pred.poses[:, UPPER] - pose[None, UPPER], axis=-1).mean(-1)
    return int(np.argmin(d)), float(d.min())


def test_view_detections_take_keeps_per_detection_fields_and_file_numbers():
    det = ViewDetections(poses=np.arange(3 * 15 * 3, dtype=float).reshape(3, 15, 3),
                         person_ids=np.array([7, 8, 9]), face=np.ones((3, 5, 3)), source_index=np.array([4, 5, 6]))
    sub = det.take(np.array([2, 0]))
    assert sub.num_detections == 2 and np.array_equal(sub.poses, det.poses[[2, 0]])
    assert sub.person_ids.tolist() == [9, 7] and sub.source_index.tolist() == [6, 4] and sub.face.shape == (2, 5, 3)
    assert ViewDetections(poses=det.poses).take([1]).detection_numbers.tolist() == [1]  # row order numbering
    assert det.take(np.zeros(0, int)).num_detections == 0


@pytest.mark.parametrize("method", ["compose", "dispose-stage1"])
@pytest.mark.parametrize("visible_in", [(), (2,)])
def test_people_hidden_below_the_waist_are_found(ring_cameras, rng, method, visible_in):
    """Person 0's lower body is hidden (a desk) in every camera but ``visible_in``: no multi-view root."""
    people = random_people(rng, 3)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)
    views = _hide_lower_body(views, 0, [v for v in range(5) if v not in visible_in])
    frame = Frame(index=0, cameras=ring_cameras, views=views)
    off = make_method(method, PipelineConfig(associate_leftovers=False))(frame)
    on = make_method(method, PipelineConfig())(frame)
    assert _nearest(off, people[0])[1] > 300  # the root-based association does not find it
    i, err = _nearest(on, people[0])
    assert err < 30 and on.edges[i].tolist() == [0, 0, 0, 0, 0]
    assert on.poses.shape[0] == 3
    for p in (1, 2):  # the others as before
        j, _ = _nearest(on, people[p])
        k, _ = _nearest(off, people[p])
        np.testing.assert_allclose(on.poses[j], off.poses[k])


@pytest.mark.parametrize("num_views,min_views,found", [(3, None, True), (4, None, False), (3, 3, False)])
def test_two_view_left_overs_join_on_three_camera_rigs_only(rng, num_views, min_views, found):
    """Person 0, hidden below the waist and seen by two cameras: a left-over person of two views joins on a
    3-camera rig (by default the view minimum is 3, capped at V - 1), not on a rig of 4, nor when the
    minimum is set to 3 (a number is used as given)."""
    cams = ring_cams(num_views)
    people = random_people(rng, 3)
    views = make_views(cams, people, rng, noise_px=1.0, shuffle=False, hidden={v: [0] for v in range(2, num_views)})
    views = _hide_lower_body(views, 0, [0, 1])
    frame = Frame(index=0, cameras=cams, views=views)
    pred = make_method("compose", PipelineConfig(leftover_min_views=min_views))(frame)
    i, err = _nearest(pred, people[0])
    assert (err < 30) == found
    if found:
        assert pred.edges[i].tolist() == [0, 0, -1] and pred.poses.shape[0] == 3
    else:
        assert pred.poses.shape[0] == 2


def test_left_over_detections_of_a_found_person_make_no_second_person(ring_cameras, rng):
    """Person 0 found in views 0 and 4 only: its detections of views 1-3 are left over; they are that
    person (within duplicate_mm), not a new one."""
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)
    edges = torch.tensor([[0, -1, -1, -1, 0], [1, 1, 1, 1, 1]])
    found = Association(edges=edges, scores=torch.ones(2, dtype=torch.float64), method="compose")
    assert associate_leftovers(ring_cameras, views, found) is found
    assert associate_leftovers(ring_cameras, views, found, min_views=2) is found  # (not only min_views)
    dup = associate_leftovers(ring_cameras, views, found, duplicate_mm=0.0, min_views=2)
    assert dup.num_people == 3 and (dup.edges[2, 1:4] == 0).any()  # the duplicate test is what keeps it out


def test_association_function_contract(ring_cameras, rng):
    people = random_people(rng, 2)
    views = _hide_lower_body(make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False), 1, range(5))
    found = Association(edges=torch.zeros((1, 5), dtype=torch.long), scores=torch.tensor([0.5], dtype=torch.float64),
                        method="compose")
    out = associate_leftovers(ring_cameras, views, found, MvPoseConfig())  # z-scored: splits person 1 in two
    assert out.num_people == 2 and out.edges[0].tolist() == [0] * 5 and out.edges[1].tolist() == [1] * 5
    split = associate_leftovers(ring_cameras, views, found, MvPoseConfig(), duplicate_mm=0.0, min_views=2)
    assert split.num_people == 3 and set(map(tuple, split.edges[1:].tolist())) == {(-1, -1, -1, 1, 1),
                                                                                   (1, 1, 1, -1, -1)}
    assert 0 < float(out.scores[1]) <= 0.5 and out.method == "compose"
    as_mvpose = replace(found, method="mvpose")  # MvPose already matched every detection
    assert associate_leftovers(ring_cameras, views, as_mvpose) is as_mvpose
    none = Association.empty(5, "compose")  # nobody found: the left-overs are the whole frame
    assert associate_leftovers(ring_cameras, views, none).num_people == 2
    strict = MvPoseConfig(min_cluster_views=6)  # more views than the rig has: nothing can be added
    assert associate_leftovers(ring_cameras, views, found, strict) is found


def test_merge_split_people(ring_cameras, rng):
    from dispose.solvers.pose_triangulation import PoseTriangulationConfig, merge_split_people
    people = random_people(rng, 2)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)
    halves = Association(edges=torch.tensor([[0, 0, -1, -1, -1], [-1, -1, 0, 0, 0], [1, 1, 1, 1, 1]]),
                         scores=torch.tensor([0.2, 0.7, 0.9], dtype=torch.float64), method="t")
    out = merge_split_people(ring_cameras, views, halves)
    assert out.edges.tolist() == [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]] and out.scores.tolist() == [0.7, 0.9]
    off = PoseTriangulationConfig(merge_split_mm=0.0)
    assert merge_split_people(ring_cameras, views, halves, off) is halves
    apart = Association(edges=torch.tensor([[0, 0, -1, -1, -1], [-1, -1, 1, 1, 1]]),  # two people, no common view
                        scores=torch.ones(2, dtype=torch.float64), method="t")
    assert merge_split_people(ring_cameras, views, apart) is apart
    shared = Association(edges=torch.tensor([[0, 0, 0, -1, -1], [-1, -1, 0, 0, 0]]),  # one view in common
                         scores=torch.ones(2, dtype=torch.float64), method="t")
    assert merge_split_people(ring_cameras, views, shared) is shared


def test_a_lone_person_that_mvpose_splits_is_one_person(ring_cameras):
    """MvPose's z-scored affinity has no other person to compare with: seed 3 splits the five views in two."""
    from dispose.solvers.mvpose import solve_mvpose
    from dispose.solvers.pose_triangulation import PoseTriangulationConfig
    rng = np.random.default_rng(3)
    people = random_people(rng, 1)
    views = make_views(ring_cameras, people, rng, noise_px=1.0, shuffle=False)
    assert solve_mvpose(ring_cameras, views).num_people == 2
    frame = Frame(index=0, cameras=ring_cameras, views=views)
    pred = make_method("mvpose")(frame)
    assert pred.edges.tolist() == [[0, 0, 0, 0, 0]]
    off = PipelineConfig(triangulation=PoseTriangulationConfig(merge_split_mm=0.0))
    assert make_method("mvpose", off)(frame).poses.shape[0] == 2


def test_pseudo_labels_of_a_lone_person_that_mvpose_splits(ring_cameras):
    from dispose.solvers.mvpose import solve_mvpose
    from dispose.solvers.pseudo_labels import PseudoLabelConfig, label_frame
    rng = np.random.default_rng(3)
    views = make_views(ring_cameras, random_people(rng, 1), rng, noise_px=1.0, shuffle=False)
    frame = Frame(index=0, cameras=ring_cameras, views=views)
    label = label_frame(frame, lambda cams, v: solve_mvpose(cams, v))
    assert label.correspondences.tolist() == [[0, 0, 0, -1, 0]]  # the two clusters (0, 1) and (2, 4), merged
    cfg = PseudoLabelConfig()
    off = replace(cfg, triangulation=replace(cfg.triangulation, merge_split_mm=0.0))
    assert label_frame(frame, lambda cams, v: solve_mvpose(cams, v), off).correspondences.shape[0] == 2
