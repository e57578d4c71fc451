"""The left/right check of a finished run: people triangulated from keypoints whose left and right are swapped."""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from dispose.data.skeletons import PANOPTIC15
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.handedness import MIRRORED_MIN_PEOPLE, nose_behind_share
from dispose.pipeline.methods import make_method
from dispose.pipeline.run import run_method

pytestmark = pytest.mark.usefixtures("one_thread")
NAMES = list(PANOPTIC15.joints)
SWAP = [NAMES.index({"l": "r", "r": "l"}[n[0]] + n[1:]) if n[:2] in ("l_", "r_") else i for i, n in enumerate(NAMES)]


def _mirrored(frames):
    return [replace(f, views=tuple(replace(v, poses=np.asarray(v.poses)[:, SWAP]) for v in f.views)) for f in frames]


def _run(frames):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        preds, _ = run_method(make_method("mvpose"), frames, progress=False)
    return preds, [str(w.message) for w in caught if "left and right look swapped" in str(w.message)]


def test_left_and_right_swapped_in_every_camera_is_named():
    frames = generate_frames(SceneConfig(num_people=(3, 3), num_views=4, seed=6), 10)
    preds, said = _run(frames)
    share, people = nose_behind_share(preds)
    assert said == [] and share < 0.05 and people >= MIRRORED_MIN_PEOPLE
    preds, said = _run(_mirrored(frames))
    share, people = nose_behind_share(preds)
    assert share > 0.95 and len(said) == 1 and "joint order" in said[0]


def test_too_few_people_say_nothing():
    frames = _mirrored(generate_frames(SceneConfig(num_people=(1, 1), num_views=4, seed=6), 3))
    preds, said = _run(frames)
    assert nose_behind_share(preds)[0] > 0.95 and said == []
    assert nose_behind_share([]) == (0.0, 0)


def test_the_run_checks_take_predictions_without_valid_masks():
    """FramePrediction.valid is optional (None: every joint triangulated); the new checks crashed on it."""
    from dispose.pipeline.output import FramePrediction
    from dispose.pipeline.run import warn_about_result
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=2), 3)
    preds, _ = _run(frames)
    bare = [FramePrediction(p.frame, p.poses, p.scores, edges=p.edges) for p in preds]
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        warn_about_result(frames, bare)
    assert nose_behind_share(bare)[1] == sum(p.poses.shape[0] for p in preds)
