"""Frames that no detection file mentions (dispose.data.frame_gaps) and their entries in predict's output."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings, strategies as st

from coco_helpers import predict_from_coco_folder

from dispose.data.frame_gaps import MAX_EMPTY_PER_FRAME, frame_gaps, gaps_note, with_unmentioned_frames
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.output import read_predictions


def test_gaps_of_every_frame_and_of_a_step():
    assert frame_gaps([0, 1, 4, 2]) == frame_gaps([4, 2, 1, 0])
    g = frame_gaps([0, 1, 2, 4])
    assert (g.step, g.missing, g.unmentioned, g.filled) == (1, (3,), 1, True)
    g = frame_gaps([10, 20, 50])  # detections of every tenth frame: the frames between were not run
    assert (g.step, g.missing) == (10, (30, 40))
    assert frame_gaps([7]).missing == () and frame_gaps([]).missing == ()
    assert frame_gaps([3, 4, 5]).missing == ()


def test_indices_far_sparser_than_frames_are_not_filled():
    g = frame_gaps([0, 1, 1000])
    assert not g.filled and g.missing == () and g.unmentioned == 998
    assert "image ids" in gaps_note(g, 3)
    g = frame_gaps([0, 1, 2 + 3 * MAX_EMPTY_PER_FRAME])  # exactly the limit: filled
    assert g.filled and len(g.missing) == 3 * MAX_EMPTY_PER_FRAME


@settings(max_examples=60, deadline=None)
@given(st.sets(st.integers(-50, 200), min_size=1, max_size=30))
def test_filled_indices_are_the_steps_between_first_and_last(indices):
    g = frame_gaps(sorted(indices))
    if g.filled:
        every = sorted(set(indices) | set(g.missing))
        assert every == list(range(min(indices), max(indices) + 1, g.step))
        assert not set(g.missing) & set(indices)
        assert all((i - min(indices)) % g.step == 0 for i in indices)


def test_with_unmentioned_frames_keeps_the_frames_and_adds_empty_ones_in_order():
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 3)
    frames = [replace(f, index=i) for f, i in zip(frames, (5, 2, 9))]
    out, gaps = with_unmentioned_frames(frames)
    assert [f.index for f in out] == [2, 3, 4, 5, 6, 7, 8, 9] and gaps.missing == (3, 4, 6, 7, 8)
    kept = {f.index: f for f in out}
    assert all(kept[f.index] is f for f in frames)
    for i in gaps.missing:
        assert kept[i].cameras is frames[0].cameras and len(kept[i].views) == 3
        assert all(v.num_detections == 0 for v in kept[i].views)
    assert "5 frames between the first and the last with detections are in no detection file" in gaps_note(gaps, 3)


def test_predict_writes_an_entry_without_people_for_a_frame_no_file_mentions(tmp_path, capsys):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=4), 5)
    frames[2] = replace(frames[2], views=tuple(replace(v, poses=np.zeros((0, 15, 3)), person_ids=None)
                                               for v in frames[2].views))  # nobody detected: in no COCO file
    figs = tmp_path / "figs"
    assert predict_from_coco_folder(tmp_path, frames, "mvpose", ("--figures", str(figs))) == 0
    out = capsys.readouterr().out
    assert "1 frame between the first and the last with detections is in no detection file" in out
    preds = read_predictions(tmp_path / "poses.json")
    assert [p.frame for p in preds] == [0, 1, 2, 3, 4]
    assert preds[2].poses.shape[0] == 0 and all(p.poses.shape[0] == 2 for i, p in enumerate(preds) if i != 2)
    assert "frame_000002.png" not in {p.name for p in figs.glob("*.png")}  # nothing to draw there
