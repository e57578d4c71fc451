"""The scale check of the "no person found" warning: a rig whose translations are not in millimetres."""
from __future__ import annotations

import dataclasses

import numpy as np

import pytest

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.data.user_detections import TYPICAL_TORSO_MM, scale_hint, torso_length_estimate
from dispose.geometry import Cameras
from dispose.pipeline.methods import make_method
from dispose.pipeline.run import run_method


@pytest.fixture(scope="module")
def frames():
    return generate_frames(SceneConfig(num_people=(2, 3), num_views=4, seed=3), 6)


def _scaled(frames, factor: float):
    out = []
    for f in frames:
        c = f.cameras
        cams = Cameras.create(c.K, c.R, c.t * factor, c.dist, image_size=c.image_size, names=c.names)
        out.append(dataclasses.replace(f, cameras=cams, meta={"reader": "test"}))
    return out


def test_the_torso_estimate_follows_the_unit_of_t(frames):
    mm = torso_length_estimate(frames)
    assert 350 < mm < 650  # adults, neck to mid-hip
    assert torso_length_estimate(_scaled(frames, 0.1)) == pytest.approx(mm / 10, rel=1e-6)
    assert scale_hint(mm) == ""
    assert "(centimetres?); multiply every t by about 10" in scale_hint(mm / 10)
    assert "(metres?); multiply every t by about 1000" in scale_hint(mm / 1000)
    assert "about 10 times smaller" in scale_hint(TYPICAL_TORSO_MM / 10)
    assert "about 1000 times larger" in scale_hint(TYPICAL_TORSO_MM * 1000)  # t in mm where metres were meant
    assert "multiply every t by about 0.001" in scale_hint(TYPICAL_TORSO_MM * 1000)
    assert scale_hint(None) == ""


def test_a_factor_far_from_a_power_of_ten_is_given_as_it_is():
    hint = scale_hint(TYPICAL_TORSO_MM / 3.93)  # e.g. keypoints at half the calibration's resolution
    assert "about 3.93 times smaller" in hint and "multiply every t by about 3.93" in hint
    assert "centimetres" not in hint and "another image resolution" in hint


def test_nobody_found_in_a_centimetre_rig_says_so(frames):
    with pytest.warns(UserWarning, match="no person found.*not in millimetres \\(centimetres\\?\\)"):
        preds, _ = run_method(make_method("triangulate"), _scaled(frames, 0.1), progress=False)
    assert not any(p.poses.shape[0] for p in preds)


def test_a_camera_whose_detections_fit_worse_than_the_others_is_named():
    from dispose.pipeline.run import misfit_cameras
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=5, seed=8), 12)
    shifted = []
    for f in frames:  # camera 0's detections 25 px off, as with a calibration that does not fit it
        v0 = f.views[0]
        poses = v0.poses.copy()
        poses[..., 0] += np.where(poses[..., 2] > 0, 25.0, 0.0)
        views = (dataclasses.replace(v0, poses=poses), *f.views[1:])
        shifted.append(dataclasses.replace(f, views=views))
    method = make_method("mvpose")
    with pytest.warns(UserWarning, match=r"camera\(s\) ring_00 .* px against .* lie far from the triangulated"):
        preds, _ = run_method(method, shifted, progress=False)
    assert [b[0] for b in misfit_cameras(shifted, preds)] == ["ring_00"]
    preds, _ = run_method(method, frames, progress=False, check_result=False)
    assert misfit_cameras(frames, preds) == []
    # camera 0 of four times the resolution (a 4K camera among 960p ones), every camera's detections 2 px off at
    # its own resolution: camera 0's, noise included, are 4x as many pixels off, at the same angle; not a misfit
    # (a helper's mixed rig: 10.6 px against 3.5 flagged before the errors were scaled to one focal length)
    from dispose.geometry import Cameras
    rng = np.random.default_rng(0)
    fine = []
    for f in frames:
        c = f.cameras
        K, size = c.K.clone(), c.image_size.clone()
        K[0, :2] *= 4
        size[0] *= 4
        cams = Cameras.create(K, c.R, c.t, c.dist, size, names=c.names)
        views = []
        for v, view in enumerate(f.views):
            poses = view.poses.copy()
            poses[..., :2] += rng.normal(0.0, 2.0, poses[..., :2].shape)
            poses[..., :2] *= 4 if v == 0 else 1
            views.append(dataclasses.replace(view, poses=poses))
        fine.append(dataclasses.replace(f, cameras=cams, views=tuple(views)))
    preds, _ = run_method(method, fine, progress=False, check_result=False)
    assert misfit_cameras(fine, preds) == []


def test_expected_people_is_the_second_largest_count_of_full_detections():
    from dispose.data.frames import ViewDetections
    from dispose.pipeline.run import FEW_PEOPLE_MIN_JOINTS, expected_people
    f = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=1), 1)[0]
    person = f.views[0].poses[:1]  # a real detection (the duplicate test compares poses)

    def people(n, shift_px=300.0):  # n distinct people side by side
        return np.concatenate([person + np.array([k * shift_px, 0.0, 0.0]) for k in range(n)])
    partial = people(1).copy()
    partial[0, FEW_PEOPLE_MIN_JOINTS - 1:, 2] = 0  # FEW_PEOPLE_MIN_JOINTS - 1 joints: not counted
    views = (ViewDetections(people(4)), ViewDetections(np.concatenate([people(2), partial])),
             ViewDetections(np.zeros((0, 15, 3))))
    assert expected_people([dataclasses.replace(f, views=views)]) == 2
    assert expected_people([dataclasses.replace(f, views=(views[0], views[2], views[2]))]) == 0  # one camera
    doubled = ViewDetections(np.concatenate([people(2), people(2) + np.array([1.0, 1.0, 0.0])]))  # no NMS
    assert expected_people([dataclasses.replace(f, views=(views[0], doubled, views[2]))]) == 2


def test_far_fewer_people_than_the_detections_suggest_warns():
    import math
    import warnings
    from dispose.pipeline.output import FramePrediction
    from dispose.pipeline.run import FEW_PEOPLE_RATIO, expected_people, few_people_text, warn_about_result
    frames = generate_frames(SceneConfig(num_people=(3, 4), num_views=4, seed=5), 12)
    expected = expected_people(frames)
    assert expected >= 30
    assert few_people_text(expected, 0) is None  # the "no person found" warning's case
    enough = math.ceil(FEW_PEOPLE_RATIO * expected)
    assert few_people_text(expected, enough) is None
    assert "t = -R C, not the camera centre C" in few_people_text(expected, enough - 1)
    preds, _ = run_method(make_method("mvpose"), frames, progress=False)  # a fitting rig: no warning
    one = [FramePrediction.empty(f.index) for f in frames]
    one[0] = preds[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warn_about_result(frames, preds)
    assert not [w for w in caught if "people found" in str(w.message)]
    with pytest.warns(UserWarning, match=f"only {preds[0].poses.shape[0]} people found, although the detections "
                                         f"suggest about {expected}"):
        warn_about_result(frames, one)
