"""Tracks across frames (solvers.tracking), their identity metrics (evaluation.identity_metrics) and the
prediction file's ``track`` field."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dispose.errors import DisposeInputError
from dispose.evaluation.identity_metrics import identity_metrics
from dispose.pipeline.output import FramePrediction, entry_with_tracks, frame_entry, read_predictions, write_predictions
from dispose.pipeline.run import assign_tracks
from dispose.solvers.tracking import TrackingConfig, pose_distances, track_people

J = 15
BODY = np.random.default_rng(0).normal(0, 200, (J, 3))  # a fixed body shape around its centre, mm


def person_at(xy, rng=None, noise=0.0) -> np.ndarray:
    """(J, 3) a body centred at floor position ``xy`` (mm), with Gaussian joint noise."""
    pose = BODY + np.array([xy[0], xy[1], 900.0])
    return pose if rng is None else pose + rng.normal(0, noise, pose.shape)


def walk(frames, starts, velocities, noise=20.0, seed=0, order=None):
    """Per frame (P, J, 3) poses of people walking straight lines; ``order``(f) permutes the people of frame f."""
    rng = np.random.default_rng(seed)
    poses = []
    for f in frames:
        people = [person_at(np.add(s, np.multiply(v, f)), rng, noise) for s, v in zip(starts, velocities)]
        idx = order(f) if order else range(len(people))
        poses.append(np.stack([people[i] for i in idx]) if people else np.zeros((0, J, 3)))
    return poses


def ones(poses):
    return [np.ones(p.shape[:2], bool) for p in poses]


def test_two_people_crossing_keep_their_ids_whatever_their_order_in_each_frame():
    frames = list(range(60))
    # they walk towards each other on lines 500 mm apart at 60 mm/frame (1.8 m/s at 30 frames/s) and pass
    flip = lambda f: [1, 0] if f % 3 == 0 else [0, 1]  # noqa: E731 - the per-frame order is arbitrary
    poses = walk(frames, [(-1800, 0), (1800, 500)], [(60, 0), (-60, 0)], order=flip)
    ids = track_people(frames, poses, ones(poses))
    id_of = {person: k for k, person in enumerate(flip(0))}  # ids in the order of frame 0's list
    for f, t in zip(frames, ids):
        assert list(t) == [id_of[person] for person in flip(f)]


def test_frames_in_any_order_give_the_same_tracks():
    frames = list(range(20))
    poses = walk(frames, [(0, 0), (1500, 0), (0, 1500)], [(30, 0), (0, 30), (-20, -20)])
    ids = track_people(frames, poses, ones(poses))
    perm = np.random.default_rng(1).permutation(len(frames))
    shuffled = track_people([frames[k] for k in perm], [poses[k] for k in perm], [ones(poses)[k] for k in perm])
    for k, t in zip(perm, shuffled):
        np.testing.assert_array_equal(t, ids[k])
    assert {int(x) for t in ids for x in t} == {0, 1, 2}


def test_a_person_unseen_for_a_while_keeps_the_id_until_the_track_ends():
    cfg = TrackingConfig(max_gap_frames=10)
    seen = [0, 1, 2, 3, 11, 12, 30]  # gaps of 8 (continues) and 18 (a new track)
    poses = [person_at((10 * f, 0))[None] for f in seen]
    ids = track_people(seen, poses, ones(poses), cfg)
    assert [int(t[0]) for t in ids] == [0, 0, 0, 0, 0, 0, 1]


def test_a_jump_beyond_the_gate_starts_a_new_track_and_the_gate_widens_with_the_gap():
    cfg = TrackingConfig(max_step_mm=300.0, gap_step_mm=100.0)
    assert [int(t[0]) for t in track_people([0, 1], [person_at((0, 0))[None], person_at((350, 0))[None]],
                                            [np.ones((1, J), bool)] * 2, cfg)] == [0, 1]
    # 350 mm over 2 frames is within 300 + 100 mm
    assert [int(t[0]) for t in track_people([0, 2], [person_at((0, 0))[None], person_at((350, 0))[None]],
                                            [np.ones((1, J), bool)] * 2, cfg)] == [0, 0]


def test_people_appearing_and_leaving_and_empty_frames():
    frames = [0, 1, 2, 3, 4]
    poses = [person_at((0, 0))[None], np.zeros((0, J, 3)),
             np.stack([person_at((0, 0)), person_at((2000, 0))]), person_at((2000, 0))[None], np.zeros((0, J, 3))]
    ids = track_people(frames, poses, ones(poses))
    assert [list(t) for t in ids] == [[0], [], [0, 1], [1], []]
    assert track_people([], [], []) == []


def test_the_distance_prefers_the_joints_both_poses_have():
    a, b = person_at((0, 0))[None], person_at((0, 0))[None].copy()
    b[0, 5:] += 5000.0  # unmeasured estimates far off
    va, vb = np.ones((1, J), bool), np.zeros((1, J), bool)
    vb[0, :5] = True
    assert pose_distances(a, va, b, vb, min_common=3)[0, 0] == pytest.approx(0.0)
    assert pose_distances(a, va, b, vb, min_common=6)[0, 0] > 1000  # too few common joints: every joint
    ids = track_people([0, 1], [a, b], [va, vb])
    assert [int(t[0]) for t in ids] == [0, 0]


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(DisposeInputError, match="tracking"):
        TrackingConfig(max_step_mm=0.0)
    with pytest.raises(DisposeInputError, match="twice"):
        track_people([1, 1], [np.zeros((0, J, 3))] * 2, [np.zeros((0, J), bool)] * 2)


def test_identity_metrics_count_switches_swaps_and_fragments():
    d = np.array([[0.0, 900.0], [900.0, 0.0]])  # prediction k is ground-truth person k
    gt = np.array([7, 8])
    r = identity_metrics([d, d, d], [np.array([0, 1])] * 3, [gt] * 3)
    assert (r.id_switches, r.tracks_per_person, r.matched, r.person_frames, r.people) == (0, 1.0, 6, 6, 2)
    swapped = identity_metrics([d, d], [np.array([0, 1]), np.array([1, 0])], [gt] * 2)
    assert swapped.id_switches == 2 and swapped.tracks_per_person == 2.0
    # a person's track breaks into a new one: one switch, 1.5 tracks per person
    broken = identity_metrics([d, d], [np.array([0, 1]), np.array([2, 1])], [gt] * 2)
    assert broken.id_switches == 1 and broken.tracks_per_person == 1.5 and broken.tracks == 3
    # a prediction beyond 500 mm is not that person; an unmatched frame does not reset the person's track
    far = identity_metrics([d[:1], np.full((1, 2), 600.0), d[:1]], [np.array([0])] * 3, [gt] * 3)
    assert far.matched == 2 and far.id_switches == 0 and far.person_frames == 6
    assert identity_metrics([np.zeros((0, 1))], [np.zeros(0, int)], [np.array([3])]).matched == 0


def test_tracks_round_trip_through_the_prediction_file(tmp_path):
    poses = walk([0, 1, 2], [(0, 0), (1500, 0)], [(20, 0), (0, 20)])
    preds = assign_tracks([FramePrediction(f, p, np.ones(len(p)), np.ones(p.shape[:2], bool))
                           for f, p in zip([0, 1, 2], poses)] + [FramePrediction.empty(3)])
    write_predictions(tmp_path / "p.json", preds, "test")
    back = read_predictions(tmp_path / "p.json")
    assert [list(p.track) for p in back] == [[0, 1], [0, 1], [0, 1], []]
    entry = frame_entry(FramePrediction(5, poses[0], np.ones(2), np.ones((2, J), bool)))
    assert "track" not in entry["people"][0] and entry_with_tracks(entry, None) is entry
    assert [p["track"] for p in entry_with_tracks(entry, np.array([4, 2]))["people"]] == [4, 2]
    with pytest.raises(ValueError, match="2 people"):
        entry_with_tracks(entry, np.array([1]))


@pytest.mark.parametrize("bad", [-1, True, "0", 1.5, None])
def test_a_bad_track_in_a_file_is_an_error_naming_the_person(tmp_path, bad):
    poses = walk([0], [(0, 0), (1500, 0)], [(0, 0), (0, 0)])
    write_predictions(tmp_path / "p.json", assign_tracks([FramePrediction(0, poses[0], np.ones(2))]), "test")
    doc = json.loads((tmp_path / "p.json").read_text())
    doc["frames"][0]["people"][1]["track"] = bad
    (tmp_path / "p.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match=r"people\[1\]\.track"):
        read_predictions(tmp_path / "p.json")


def test_score_identities_tracks_each_sequence_apart():
    import dataclasses

    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.pipeline.run import score_identities

    a, b = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=0), 2)
    # two sequences with the same frame numbers 0..2 and actor ids, people standing still; predictions = truth
    both = [dataclasses.replace(f, index=i, meta={**f.meta, "sequence": s}) for s, f in (("a", a), ("b", b))
            for i in range(3)]
    preds = [FramePrediction(f.index, f.gt.poses, np.ones(f.gt.num_people), f.gt.visible) for f in both]
    r = score_identities(both, preds)
    assert (r.frames, r.people, r.person_frames, r.matched, r.id_switches, r.tracks) == (6, 4, 12, 12, 0, 4)


def test_the_online_tracker_gives_the_batch_ids_and_refuses_frames_out_of_order():
    from dispose.solvers.tracking import Tracker

    frames = list(range(12))
    poses = walk(frames, [(0, 0), (1500, 0)], [(40, 0), (0, 40)], order=lambda f: [1, 0] if f % 2 else [0, 1])
    batch = track_people(frames, poses, ones(poses))
    tracker = Tracker()
    for f, p, t in zip(frames, poses, batch):
        np.testing.assert_array_equal(tracker.update(f, p, np.ones(p.shape[:2], bool)), t)
    assert tracker.num_tracks == 2
    with pytest.raises(DisposeInputError, match="increasing order"):
        tracker.update(5, poses[5], np.ones((2, J), bool))


def test_nan_joints_count_as_unmeasured_and_valid_may_be_left_out():
    from dispose.solvers.tracking import Tracker
    poses = walk(range(3), [(0, 0), (1500, 0)], [(20, 0), (0, 20)])
    holed = [p.copy() for p in poses]
    for p in holed:
        p[:, 4] = np.nan  # an unmeasured joint given as NaN
    valid = [np.isfinite(p).all(-1) for p in holed]
    assert [list(t) for t in track_people(range(3), holed, valid)] == [[0, 1]] * 3
    assert [list(t) for t in track_people(range(3), holed, [None] * 3)] == [[0, 1]] * 3
    all_nan = np.full((1, J, 3), np.nan)
    assert pose_distances(all_nan, np.ones((1, J), bool), poses[0], np.ones((2, J), bool), 3).tolist() == [[np.inf] * 2]
    tracker = Tracker()
    assert list(tracker.update(0, poses[0])) == [0, 1]  # valid=None: every joint measured
    with pytest.raises(DisposeInputError, match="poses .* and valid"):
        tracker.update(1, poses[1], np.ones((3, J), bool))


def test_frame_indices_must_be_integers_and_increase_even_across_empty_frames():
    from dispose.solvers.tracking import Tracker
    with pytest.raises(DisposeInputError, match="is not an integer"):
        track_people([0.5, 0.7], [np.zeros((0, J, 3))] * 2, [None] * 2)
    tracker = Tracker()
    tracker.update(5, np.zeros((0, J, 3)))
    with pytest.raises(DisposeInputError, match="increasing order"):
        tracker.update(5, person_at((0, 0))[None])


def test_a_person_keeps_its_track_while_it_stays_near_as_clear_mot_says():
    # both predictions lie within 500 mm of both people; the frame's best one-to-one matching flips, but
    # each person's own track is still near it: no switch (a fresh matching every frame would count 2 a frame)
    near = np.array([[100.0, 300.0], [250.0, 120.0]])
    flipped = np.array([[300.0, 100.0], [120.0, 250.0]])
    r = identity_metrics([near, flipped, near], [np.array([0, 1])] * 3, [np.array([7, 8])] * 3)
    assert r.id_switches == 0 and r.tracks_per_person == 1.0 and r.matched == 6


def test_a_gap_longer_than_the_tracks_last_starts_a_new_scored_segment():
    import dataclasses

    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.pipeline.run import score_identities

    (a,) = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=0), 1)
    cfg = TrackingConfig(max_gap_frames=5)
    frames = [dataclasses.replace(a, index=i) for i in (0, 1, 2, 40, 41)]  # two ranges, as Campus's test split
    preds = [FramePrediction(f.index, f.gt.poses, np.ones(2), f.gt.visible) for f in frames]
    r = score_identities(frames, preds, cfg)
    assert (r.id_switches, r.tracks_per_person, r.people, r.matched) == (0, 1.0, 2, 10)  # 2 people, each once
    # frames without ground truth are tracked too (as predict does) but not scored
    frames[1] = dataclasses.replace(frames[1], gt=None)
    assert score_identities(frames, preds, cfg).matched == 8


def test_a_track_taken_over_by_another_person_is_kept_by_that_person_whatever_the_column_order():
    # frame 1: person 0 on track 5; frame 2: 0 missed, person 1 takes track 5; frame 3: track 5 lies near both,
    # track 9 near person 1 only: 1 keeps track 5 (its last owner), 0 is left unmatched, whatever the order
    inf = np.inf
    d = [np.array([[10.0, inf]]), np.array([[inf, 10.0]]), np.array([[100.0, 50.0], [inf, 60.0]])]
    tracks = [np.array([5]), np.array([5]), np.array([5, 9])]
    for order in ([0, 1], [1, 0]):
        r = identity_metrics([x[:, order] for x in d], tracks, [np.array(order)] * 3)
        assert (r.matched, r.id_switches) == (3, 0)
    # a real track id of -1 is a track like any other (it was the "no track yet" marker)
    d = np.array([[100.0, 300.0], [50.0, inf]])
    assert identity_metrics([d], [np.array([-1, 7])], [np.array([0, 1])]).matched == 2


def test_empty_frames_in_any_form_and_a_refused_frame_leave_the_tracker_usable():
    from dispose.solvers.tracking import Tracker
    tracker = Tracker()
    assert list(tracker.update(0, person_at((0, 0))[None])) == [0]
    assert tracker.update(1, []).shape == (0,) and tracker.update(2, np.zeros((0,))).shape == (0,)
    with pytest.raises(DisposeInputError, match="the tracks have 15 joints"):
        tracker.update(3, np.zeros((1, 14, 3)))
    assert list(tracker.update(3, person_at((10, 0))[None])) == [0]  # the refused frame changed nothing


def test_two_people_hidden_while_they_cross_keep_their_ids_by_their_motion():
    # head-on walkers 600 mm apart at 70 mm/frame, both unseen for 19 frames around the crossing: each comes
    # out near where the other went in; without the motion model the two ids were swapped
    frames = list(range(60))
    poses = walk(frames, [(-2000, 0), (2000, 600)], [(70, 0), (-70, 0)], noise=10.0)
    hidden = set(range(20, 39))
    kept = [f for f in frames if f not in hidden]
    ids = track_people(kept, [poses[f] for f in kept], [None] * len(kept))
    assert all(list(t) == [0, 1] for t in ids)
    static = track_people(kept, [poses[f] for f in kept], [None] * len(kept), TrackingConfig(velocity_smoothing=0))
    assert list(static[-1]) == [1, 0]  # the swap the motion model prevents


def test_a_person_tracked_in_the_frame_before_keeps_its_track_when_passing_a_hidden_persons_place():
    # A stands at the origin and is hidden from frame 5 to 24; a runner at 200 mm/frame passes right over A's
    # place at frame 15; A then reappears: both keep their ids (the runner used to take A's track, then A the
    # runner's)
    frames = list(range(30))
    runner = walk(frames, [(-3000, 0)], [(200, 0)], noise=5.0)
    standing = walk(frames, [(0, 0)], [(0, 0)], noise=5.0, seed=1)
    poses = [np.concatenate([standing[f], runner[f]]) if not 5 <= f < 25 else runner[f] for f in frames]
    ids = track_people(frames, poses, [None] * len(frames))
    assert all(list(t) == ([0, 1] if len(t) == 2 else [1]) for t in ids)


def test_a_one_frame_outlier_pose_does_not_take_the_person_over():
    """Shelf, frame 483 (a fresh-user audit): one pose 40 cm off its path started a new track, and the cascade
    (recent tracks first) gave the person that track from the next frame on; now the nearer older track wins."""
    from dispose.solvers.tracking import TrackingConfig, track_people
    rng = np.random.default_rng(0)
    base = rng.normal(0, 200, (15, 3))
    path = [base + [10.0 * k, 0, 0] for k in range(20)]
    path[10] = path[10] + [405.0, 0, 0]  # one outlier frame beyond the 400 mm gate: a track of its own
    ids = track_people(list(range(20)), [p[None] for p in path], [None] * 20)
    assert ids[10][0] != ids[9][0]  # the outlier frame is its own track
    assert all(ids[k][0] == ids[0][0] for k in range(20) if k != 10)  # the person keeps its track
    old = track_people(list(range(20)), [p[None] for p in path], [None] * 20, TrackingConfig(older_nearer_ratio=0))
    assert old[11][0] == old[10][0] != old[9][0]  # before: handed on to the outlier's track
