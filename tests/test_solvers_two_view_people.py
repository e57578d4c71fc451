"""drop_inconsistent_pairs: people of two views that are not one person (two people's detections, or an
onlooker's detection paired with a detection that a person of more views explains)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from dispose.assignment.types import Association
from dispose.pipeline.methods import PipelineConfig, poses_from_association
from dispose.data.frames import ViewDetections
from dispose.solvers.pose_triangulation import (PoseTriangulationConfig, drop_inconsistent_pairs, drop_unseen_pairs,
                                                drop_unused_views, triangulate_people)
from solvers_scene import make_views, random_people

CFG = PoseTriangulationConfig()
VIEW = 1  # the view whose detection of person 0 the ghost pair takes


def _association(rows) -> Association:
    edges = torch.as_tensor(rows, dtype=torch.long)
    return Association(edges=edges, scores=torch.ones(len(rows), dtype=torch.float64), method="test")


def _row(views, person: int, used) -> list[int]:
    """Person ``person``'s detection row in each view of ``used`` (-1 elsewhere)."""
    return [int(np.nonzero(v.person_ids == person)[0][0]) if k in used else -1 for k, v in enumerate(views)]


def _drop(cams, views, rows, cfg=CFG) -> list[list[int]]:
    assoc = _association(rows)
    out = drop_inconsistent_pairs(cams, views, assoc, triangulate_people(cams, views, assoc, cfg), cfg)
    return out.edges.tolist()


def test_two_peoples_detections_paired_are_removed_and_real_pairs_kept(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    real = _row(views, 0, (0, 1))
    mixed = [a if k == 0 else b for k, (a, b) in enumerate(zip(_row(views, 1, (0,)), _row(views, 0, (2,))))]
    full = _row(views, 1, (1, 2, 3, 4))
    assert _drop(ring_cameras, views, [real, mixed, full]) == [real, full]
    assert _drop(ring_cameras, views, [real, mixed], replace(CFG, pair_outlier_px=0.0, pair_reclaim=False)) == \
        [real, mixed]


def _ghost_scene(cams, rng, depth_scale: float, onlooker_views=(0,)):
    """Two people seen everywhere and, in ``onlooker_views`` only, an 'onlooker' whose joints lie on the
    rays of camera ``VIEW`` through person 0's joints, ``depth_scale`` times as far: the onlooker's
    detections with person 0's in ``VIEW`` triangulate exactly, to the onlooker."""
    people = random_people(rng, 2)
    centre = cams.centers()[VIEW].numpy()
    onlooker = centre + depth_scale * (people[0] - centre)
    views = make_views(cams, np.concatenate([people, onlooker[None]]), rng, noise_px=0.0,
                       hidden={v: [2] for v in range(cams.num_views) if v not in onlooker_views})
    ghost = _row(views, 2, onlooker_views)
    ghost[VIEW] = _row(views, 0, (VIEW,))[VIEW]
    others = set(range(cams.num_views)) - {VIEW}
    return views, [_row(views, 0, others), _row(views, 1, range(cams.num_views)), ghost]


def test_a_pair_explained_by_a_nearer_person_is_removed(ring_cameras, rng):
    views, (person, other, ghost) = _ghost_scene(ring_cameras, rng, depth_scale=1.3)  # onlooker behind person 0
    assert _drop(ring_cameras, views, [person, other, ghost]) == [person, other]
    assert _drop(ring_cameras, views, [person, other, ghost], replace(CFG, pair_reclaim_nearer_only=True)) == \
        [person, other]
    assert _drop(ring_cameras, views, [person, other, ghost], replace(CFG, pair_reclaim=False)) == \
        [person, other, ghost]  # it fits one pose: only the reclaim finds it


def test_a_pair_in_front_of_the_person_stays_only_when_asked(ring_cameras, rng):
    views, (person, other, ghost) = _ghost_scene(ring_cameras, rng, depth_scale=0.7)  # onlooker in front
    assert _drop(ring_cameras, views, [person, other, ghost]) == [person, other]
    assert _drop(ring_cameras, views, [person, other, ghost], replace(CFG, pair_reclaim_nearer_only=True)) == \
        [person, other, ghost]


def test_people_of_more_views_are_never_removed(ring_cameras, rng):
    # the onlooker seen by cameras 0 and 3 too: three views that fit one pose, of which one is person 0's
    views, (person, other, triple) = _ghost_scene(ring_cameras, rng, depth_scale=1.3, onlooker_views=(0, 3))
    assoc = _association([person, other, triple])
    tri = triangulate_people(ring_cameras, views, assoc, CFG)
    assert drop_inconsistent_pairs(ring_cameras, views, assoc, tri, CFG) is assoc


def test_the_pipeline_gives_the_reclaimed_detection_back(ring_cameras, rng):
    views, (person, other, ghost) = _ghost_scene(ring_cameras, rng, depth_scale=1.3)
    pred = poses_from_association(ring_cameras, views, _association([person, other, ghost]), PipelineConfig(), 0)
    full = _row(views, 0, range(ring_cameras.num_views))
    assert pred.edges.tolist() == [full, other]  # the ghost is gone and person 0 has its view back
    kept = replace(PipelineConfig().triangulation, pair_outlier_px=0.0, pair_reclaim=False)
    pred = poses_from_association(ring_cameras, views, _association([person, other, ghost]),
                                  replace(PipelineConfig(), triangulation=kept), 0)
    assert pred.poses.shape[0] == 3


def test_no_person_left_is_an_empty_prediction(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    mixed = [a if k == 0 else b for k, (a, b) in enumerate(zip(_row(views, 1, (0,)), _row(views, 0, (2,))))]
    cfg = PipelineConfig(associate_leftovers=False)  # (which would find the two people in the detections)
    pred = poses_from_association(ring_cameras, views, _association([mixed]), cfg, 7)
    assert pred.frame == 7 and pred.poses.shape == (0, 15, 3)



def test_a_detection_of_which_no_joint_is_used_leaves_its_person(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    faint = ViewDetections(poses=views[3].poses * np.array([1.0, 1.0, 0.1]), person_ids=views[3].person_ids)
    views = views[:3] + (faint,) + views[4:]  # every joint of camera 3 below confidence_threshold (0.3)
    rows = [_row(views, 0, range(5)), _row(views, 1, range(5))]
    assoc = _association(rows)
    out = drop_unused_views(assoc, triangulate_people(ring_cameras, views, assoc, CFG))
    assert out.edges.tolist() == [[e if v != 3 else -1 for v, e in enumerate(r)] for r in rows]
    assoc = _association([_row(views, 0, (0, 1, 2, 4))])
    assert drop_unused_views(assoc, triangulate_people(ring_cameras, views, assoc, CFG)) is assoc


def test_every_disagreeing_view_is_dropped_not_only_the_worst(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    wrong = [a if v < 3 else b for v, (a, b) in enumerate(zip(_row(views, 0, range(5)), _row(views, 1, range(5))))]
    rest = _row(views, 1, (0, 1, 2))  # person 1 without the two views person 0 took
    pred = poses_from_association(ring_cameras, views, _association([wrong, rest]), PipelineConfig(), 0)
    # camera 4: person 1's detection, which no joint of person 0 used, leaves it; the left-over step then gives
    # both people their own. Camera 3: person 1's detection fails person 0's view test (once camera 4's is
    # gone); the left-over step after the view test gives both people their own there too.
    assert pred.edges.tolist() == [_row(views, 0, range(5)), _row(views, 1, range(5))]
    no_attach = replace(PipelineConfig(), attach_unassociated=False)
    pred = poses_from_association(ring_cameras, views, _association([wrong, rest]), no_attach, 0)
    assert pred.edges.tolist() == [_row(views, 0, (0, 1, 2)), _row(views, 1, (0, 1, 2))]


def _split_and_crossed(cams, rng):
    """People 0 and 1 split by the association into ``(a0, a1, -)`` and ``(b0, -, b2)``, and a third
    'person' ``(-, b1, a2)`` made of their missing detections (Stage I's failure on three neighbouring
    cameras), on the first three views of ``cams``."""
    views = make_views(cams, random_people(rng, 2), rng)
    a, b = _row(views, 0, (0, 1)), _row(views, 1, (0, 2))
    cross = [-1] * cams.num_views
    cross[1], cross[2] = _row(views, 1, (1,))[1], _row(views, 0, (2,))[2]
    return views, a, b, cross


def test_a_pair_made_of_two_split_peoples_missing_detections_is_removed(ring_cameras, rng):
    views, a, b, cross = _split_and_crossed(ring_cameras, rng)
    no_error_test = replace(CFG, pair_outlier_px=0.0)  # it must not depend on the reprojection error
    assert _drop(ring_cameras, views, [a, b, cross], no_error_test) == [a, b]
    assert _drop(ring_cameras, views, [a, b, cross], replace(no_error_test, pair_cross_reclaim=False)) == [a, b, cross]


def test_a_pair_with_one_detection_claimed_by_an_equal_person_stays(ring_cameras, rng):
    views = make_views(ring_cameras, random_people(rng, 3), rng)
    a, full = _row(views, 0, (0, 2)), _row(views, 2, range(ring_cameras.num_views))
    half = [-1] * ring_cameras.num_views  # view 1: person 0's detection (a lacks view 1), view 3: person 1's
    half[1], half[3] = _row(views, 0, (1,))[1], _row(views, 1, (3,))[3]  # (nobody in the association has it)
    rows = [a, full, half]
    no_error_test = replace(CFG, pair_outlier_px=0.0)
    assert _drop(ring_cameras, views, rows, no_error_test) == rows  # only one of half's detections is a's


def test_the_pipeline_rebuilds_the_two_split_people():
    from ring_rigs import ring_cams
    cams = ring_cams(3)
    views, a, b, cross = _split_and_crossed(cams, np.random.default_rng(5))
    tri = replace(PipelineConfig().triangulation, pair_outlier_px=0.0)
    pred = poses_from_association(cams, views, _association([a, b, cross]),
                                  replace(PipelineConfig(), triangulation=tri), 0)
    assert sorted(pred.edges.tolist()) == sorted([_row(views, p, range(3)) for p in (0, 1)])
    kept = replace(tri, pair_cross_reclaim=False)
    pred = poses_from_association(cams, views, _association([a, b, cross]), replace(PipelineConfig(), triangulation=kept), 0)
    assert pred.poses.shape[0] == 3


UNSEEN = replace(CFG, pair_unseen_views=2)  # opt-in


def _unseen(cams, views, rows, cfg=UNSEEN) -> list[list[int]]:
    assoc = _association(rows)
    return drop_unseen_pairs(cams, views, assoc, triangulate_people(cams, views, assoc, cfg), cfg).edges.tolist()


def test_a_pair_that_no_other_camera_detects_is_removed(ring_cameras, rng):
    # person 2 is detected by cameras 0 and 1 only, although cameras 2-4 see it: nothing is near its
    # projection there (as for two cameras whose files were swapped)
    views = make_views(ring_cameras, random_people(rng, 3), rng, hidden={v: [2] for v in (2, 3, 4)})
    full, pair = _row(views, 0, range(5)), _row(views, 2, (0, 1))
    assert _unseen(ring_cameras, views, [full, pair]) == [full]
    assert _unseen(ring_cameras, views, [full, pair], CFG) == [full, pair]  # off by default
    assert _unseen(ring_cameras, views, [full, pair], replace(CFG, pair_unseen_views=4)) == [full, pair]  # 3 unseen


def test_a_pair_whose_other_cameras_have_a_detection_near_stays(ring_cameras, rng):
    # its own detections in cameras 2-4 are there (left over: the attach step would give them): it is seen
    views = make_views(ring_cameras, random_people(rng, 2), rng)
    full, pair = _row(views, 0, range(5)), _row(views, 1, (0, 1))
    assert _unseen(ring_cameras, views, [full, pair]) == [full, pair]


def test_a_pair_removed_in_the_same_pass_claims_nothing(ring_cameras):
    """A real pair R (cameras 0, 1) must not go because a bogus pair that the error test removes, or
    another pair, lies on its rays: people that go claim no detection (an acceptance check's scene)."""
    rng = np.random.default_rng(0)
    real = random_people(rng, 1, area_mm=300.0)[0]
    c0, c1 = ring_cameras.centers()[0].numpy(), ring_cameras.centers()[1].numpy()
    behind_a, behind_b = c0 + 1.4 * (real - c0), c0 + 1.45 * (real - c0)  # on camera 0's rays through R
    other = c1 + 1.4 * (real - c1)  # a real pair behind R as camera 1 sees it

    def det(points, v):
        uv, _ = ring_cameras.project(torch.as_tensor(points))
        d = np.zeros((15, 3))
        d[:, :2], d[:, 2] = uv[v].numpy(), 0.9
        return d

    content = {0: [det(real, 0)], 1: [det(real, 1)], 2: [det(behind_a, 2)], 3: [det(behind_b, 3), det(other, 3)],
               4: [det(other, 4)]}
    views = tuple(ViewDetections(poses=np.stack(content[v])) for v in range(5))
    r, bogus, q = [0, 0, -1, -1, -1], [-1, -1, 0, 0, -1], [-1, -1, -1, 1, 0]
    assert _drop(ring_cameras, views, [r, bogus, q]) == [r, q]  # only the bogus pair (17 px) goes
    assert _drop(ring_cameras, views, [r, q]) == [r, q]
