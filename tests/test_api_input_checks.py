"""Bad input through the Python API gets a clear DisposeInputError or warning (a fresh-user audit's finds)."""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch

from dispose.data.frames import Frame, ViewDetections
from dispose.data.skeletons import to_face5, to_panoptic15
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError, listed_names
from dispose.geometry import Cameras
from dispose.pipeline.run import assign_tracks, check_in_memory_inputs, warn_about_result


def _rig(V=4, f=1000.0, size=(1280, 720)):
    frame = generate_frames(SceneConfig(num_people=(1, 1), num_views=V, seed=0), 1)[0]
    cams = frame.cameras
    return cams.K.numpy(), cams.R.numpy(), cams.t.numpy(), cams.image_size.numpy()


def test_keypoints_without_scores_and_empty_cameras():
    with pytest.raises(DisposeInputError, match="no score channel"):
        to_panoptic15(np.zeros((2, 17, 2)), "coco17")
    with pytest.raises(DisposeInputError, match="no score channel"):
        to_face5(np.zeros((2, 17, 2)), "coco17")
    assert to_panoptic15([], "coco17").shape == (0, 15, 3)  # a camera without detections
    assert to_face5([], "coco17").shape == (0, 5, 3)
    assert to_panoptic15(np.zeros((0, 17, 3)), "coco17").shape == (0, 15, 3)
    with pytest.raises(DisposeInputError, match="keypoints are not a numeric array"):
        to_panoptic15([[[1, 2, 3]] * 17, [[1, 2, 3]] * 16], "coco17")  # ragged
    with pytest.raises(DisposeInputError, match="17 joints"):
        to_panoptic15(np.zeros(51), "coco17")


@pytest.mark.parametrize("bad", [np.zeros((1, 15, 3), complex), np.zeros((1, 15, 3), bool),
                                 np.full((1, 15, 3), "1.0")])
def test_detections_must_be_real_numbers(bad):
    with pytest.raises(DisposeInputError, match="not real numbers"):
        ViewDetections(poses=bad)
    assert ViewDetections(poses=np.zeros((2, 15, 3), np.int64)).poses.dtype == np.float64


def test_cameras_refuse_other_dtypes():
    K, R, t, size = _rig()
    for dtype in (torch.float16, torch.int64):
        with pytest.raises(DisposeInputError, match="dtype"):
            Cameras.create(K, R, t, image_size=size, dtype=dtype)
    assert Cameras.create(K, R, t, image_size=size, dtype=torch.float32).dtype == torch.float32


def test_intrinsics_of_another_resolution_are_warned_about():
    K, R, t, size = _rig()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(K, R, t, image_size=size)  # the right K: silent
    twice = K.copy()
    twice[:, :2] *= 2.0  # K of images twice as large
    normalised = K.copy()
    normalised[:, 0] /= size[:, :1]
    normalised[:, 1] /= size[:, 1:]
    for K_bad in (twice, normalised):
        with pytest.warns(UserWarning, match="principal point .* lies near or beyond the edge"):
            Cameras.create(K_bad, R, t, image_size=size)


def test_camera_to_world_poses_are_named_as_the_likely_cause():
    K, _, _, size = _rig()
    # a level ring of cameras looking at the origin: camera-to-world (R^T, C) makes every -R^T t the same point
    angles = np.linspace(0, 2 * np.pi, 4, endpoint=False)
    centres = np.stack([4500 * np.cos(angles), 4500 * np.sin(angles), np.full(4, 2200.0)], 1)
    Rs = []
    for c in centres:
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        Rs.append(np.stack([x, np.cross(z, x), z]))
    Rs = np.array(Rs)
    t = -np.einsum("vij,vj->vi", Rs, centres)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Cameras.create(K, Rs, t, image_size=size)  # world-to-camera: silent
    with pytest.warns(UserWarning, match="camera-to-world"):
        Cameras.create(K, np.transpose(Rs, (0, 2, 1)), centres, image_size=size)
    with pytest.warns(UserWarning, match="metres"):
        Cameras.create(K, Rs, t / 1000.0, image_size=size)  # translations in metres
    far = -np.einsum("vij,vj->vi", Rs, centres + np.array([30000.0, 0.0, 0.0]))  # 30 m from the world origin
    with pytest.warns(UserWarning, match="metres") as record:
        Cameras.create(K, Rs, far / 1000.0, image_size=size)  # in metres: |t| ~ 30, the centres 4.5 apart
    assert not any("camera-to-world" in str(w.message) for w in record)


def test_long_camera_lists_are_shortened_in_messages():
    assert listed_names(["a", "b"]) == "'a', 'b'"
    text = listed_names([f"00_{i:02d}" for i in range(31)], limit=3)
    assert text == "'00_00', '00_01', '00_02' and 28 more"


def test_one_frame_or_prediction_where_a_list_is_expected():
    frame = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 1)[0]
    from dispose.pipeline.methods import make_method
    pred = make_method("triangulate")(frame)
    with pytest.raises(DisposeInputError, match="got one Frame"):
        check_in_memory_inputs(frame)
    with pytest.raises(DisposeInputError, match="got one Frame"):
        warn_about_result(frame, [pred])
    with pytest.raises(DisposeInputError, match="got one FramePrediction"):
        assign_tracks(pred)


def test_range_checks_tell_rigs_of_the_same_default_names_apart():
    synthetic = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=0), 2)
    small, big = [], []
    for f in synthetic:  # the same rig with default names, and at 3x the resolution (detections in its pixels)
        cams = Cameras.create(f.cameras.K, f.cameras.R, f.cameras.t, image_size=f.cameras.image_size)
        small.append(Frame(f.index, cams, f.views))
        K = f.cameras.K.clone()
        K[:, :2] *= 3
        cams = Cameras.create(K, f.cameras.R, f.cameras.t, image_size=f.cameras.image_size * 3)
        views = tuple(replace(v, poses=v.poses * np.array([3.0, 3.0, 1.0])) for v in f.views)
        big.append(Frame(f.index, cams, views))
    assert small[0].cameras.names == big[0].cameras.names  # "0", "1", "2"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_in_memory_inputs(small + big)
