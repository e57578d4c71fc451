"""The camera-agreement check of a finished run: hand-made counts, synthetic rigs, real Shelf frames."""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from dispose.data.shelf import load_shelf_campus
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.camera_agreement import (CAMERA_AGREEMENT_MIN_FRAMES, CAMERA_AGREEMENT_MIN_PEOPLE, AgreementCounts,
                                               agreement_counts, disagreeing_cameras, disagreeing_pairs,
                                               disagreement_text)
from dispose.pipeline.methods import make_method
from dispose.pipeline.run import run_method

pytestmark = pytest.mark.usefixtures("one_thread")


def test_a_pair_disagrees_when_either_direction_shares_few_people():
    counts = AgreementCounts(np.full((3, 3), 20), np.full((3, 3), 19), np.full((3, 3), 8))
    assert disagreeing_pairs(counts) == []
    counts.shared[0, 2] = 4  # camera 2 joins 4 of the 20 people of camera 0 that lie in its image
    assert disagreeing_pairs(counts) == [(0, 2, 0.2, 20)]
    counts.frames[0, 2] = CAMERA_AGREEMENT_MIN_FRAMES - 1  # in too few frames to tell (one person hidden a while)
    assert disagreeing_pairs(counts) == []
    counts.frames[0, 2] = 8
    counts.seen[0, 2] = counts.seen[2, 0] = CAMERA_AGREEMENT_MIN_PEOPLE - 1  # too few people to tell
    assert disagreeing_pairs(counts) == []
    text = disagreement_text([("a", "b", 0.2, 20)] * 8)
    assert "a and b (20 % of 20)" in text and "2 more pairs" in text and "detection file" in text


def _run(method, frames):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        preds, _ = run_method(make_method(method), frames, progress=False)
    return preds, [str(w.message) for w in caught if "rarely see the same people" in str(w.message)]


def test_fitting_synthetic_rigs_agree():
    frames = generate_frames(SceneConfig(num_people=(6, 6), num_views=6, rig="random", seed=2), 12)
    preds, said = _run("mvpose", frames)
    assert said == [] and disagreeing_cameras(frames, preds) == []
    counts = next(iter(agreement_counts(frames, preds).values()))
    off = ~np.eye(6, dtype=bool)
    assert (counts.shared[off] >= 0.9 * counts.seen[off]).all()  # nearly everyone inside a camera's image is seen by it


def test_shelf_with_three_detection_files_rotated_names_the_disagreeing_pairs(data_root):
    frames = load_shelf_campus(data_root / "shelf", "shelf", split="test")[::5]
    preds, said = _run("mvpose", frames)
    assert said == []  # the real rig agrees
    rotated = [replace(f, views=(f.views[0], f.views[1], f.views[3], f.views[4], f.views[2])) for f in frames]
    preds, said = _run("mvpose", rotated)
    assert len(said) == 1
    pairs = {(a, b) for a, b, _, _ in disagreeing_cameras(rotated, preds)}
    assert {("0", "2"), ("0", "3"), ("0", "4")} <= pairs  # every wrong camera is in a pair with a fitting one
