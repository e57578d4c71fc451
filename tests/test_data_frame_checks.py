"""The boundary checks of Frame and ViewDetections, and of the prediction writer: wrong types and shapes
get a DisposeInputError that names the field (never an AttributeError deep inside a method)."""
from __future__ import annotations

import numpy as np
import pytest

from dispose.data.frames import Frame, ViewDetections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.output import FramePrediction, read_predictions, write_predictions


@pytest.fixture(scope="module")
def frame():
    return generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=4), 1)[0]


@pytest.mark.parametrize("index", ["a", None, 1.5, True])
def test_a_frame_index_must_be_an_integer(frame, index):
    with pytest.raises(DisposeInputError, match="Frame.index"):
        Frame(index=index, cameras=frame.cameras, views=frame.views)


def test_numpy_integer_indices_and_view_lists_are_taken(frame):
    f = Frame(index=np.int64(3), cameras=frame.cameras, views=list(frame.views))
    assert f.index == 3 and isinstance(f.views, tuple)


@pytest.mark.parametrize("views", [[np.zeros((1, 15, 3))] * 3, None, "views"])
def test_views_must_be_view_detections(frame, views):
    with pytest.raises(DisposeInputError, match="Frame.views.*ViewDetections"):
        Frame(index=0, cameras=frame.cameras, views=views)


@pytest.mark.parametrize("cameras", [None, {"K": 1}])
def test_cameras_must_be_cameras(frame, cameras):
    with pytest.raises(DisposeInputError, match="Frame.cameras"):
        Frame(index=0, cameras=cameras, views=frame.views)


def test_float16_detections_are_stored_as_float64():
    poses = (np.random.default_rng(0).uniform(0, 1000, (2, 15, 3))).astype(np.float16)
    det = ViewDetections(poses=poses)
    assert det.poses.dtype == np.float64 and np.allclose(det.poses, poses.astype(np.float64))
    assert ViewDetections(poses=poses.astype(np.float32)).poses.dtype == np.float32  # kept as given


@pytest.mark.parametrize("field, value", [("face", np.zeros((2, 4, 3))), ("face", np.zeros((1, 5, 3))),
                                          ("face", np.zeros((2, 5, 2))), ("person_ids", np.zeros(3, int)),
                                          ("face", "nose")])
def test_per_detection_fields_must_have_one_row_per_detection(field, value):
    with pytest.raises(DisposeInputError, match=f"ViewDetections.{field}"):
        ViewDetections(poses=np.zeros((2, 15, 3)), **{field: value})


def test_an_unknown_joint_set_is_refused():
    with pytest.raises(DisposeInputError, match="source_joint_set.*body25"):
        ViewDetections(poses=np.zeros((1, 15, 3)), source_joint_set="bogus")


def test_the_writer_refuses_a_frame_given_twice(tmp_path):
    pred = FramePrediction(0, np.zeros((1, 15, 3)), np.ones(1), np.ones((1, 15), bool))
    with pytest.raises(DisposeInputError, match="frame 0 is given twice"):
        write_predictions(tmp_path / "p.json", [pred, pred], "test")
    assert not (tmp_path / "p.json").exists()
    write_predictions(tmp_path / "p.json", [pred], "test")
    assert [p.frame for p in read_predictions(tmp_path / "p.json")] == [0]


def test_run_method_names_a_single_frame_passed_for_a_list(frame):
    from dispose.pipeline.methods import make_method
    from dispose.pipeline.run import run_method
    with pytest.raises(DisposeInputError, match="got one Frame.*run_method\\(method, \\[frame\\]\\)"):
        run_method(make_method("triangulate"), frame, progress=False)


def test_one_camera_is_said_to_be_too_few_for_any_method(frame):
    from dispose.pipeline.methods import make_method
    from dispose.pipeline.run import run_method
    one = Frame(index=0, cameras=frame.cameras.subset([0]), views=frame.views[:1])
    with pytest.warns(UserWarning, match="no method can triangulate a person from a single view"):
        preds, _ = run_method(make_method("dispose-stage1"), [one], progress=False)
    assert preds[0].poses.shape[0] == 0


def test_compose_on_a_large_rig_warns_once_that_it_is_slow():
    import warnings
    from dispose.pipeline.methods import COMPOSE_SLOW_VIEWS, make_method
    big = generate_frames(SceneConfig(num_people=(1, 1), num_views=COMPOSE_SLOW_VIEWS, seed=2), 2)
    method = make_method("compose")
    with pytest.warns(UserWarning, match=f"compose with {COMPOSE_SLOW_VIEWS} cameras can take seconds per frame"):
        method(big[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        method(big[1])  # once per camera count
        make_method("mvpose")(big[0])  # mvpose is not slow there


def test_a_frame_without_people_has_empty_arrays_like_the_others(frame):
    from dispose.pipeline.methods import make_method
    empty = Frame(index=1, cameras=frame.cameras, views=tuple(ViewDetections.empty() for _ in frame.views))
    for name in ("triangulate", "mvpose"):
        p = make_method(name)(empty)
        assert p.edges.shape == (0, 3) and p.detections.shape == (0, 3) and p.completed.shape == (0, 15)
        assert p.edges[:, 0].shape == (0,)  # indexing works as for a frame with people


def test_the_writer_refuses_what_the_reader_would(frame, tmp_path):
    from dispose.pipeline.methods import make_method
    pred = make_method("triangulate")(frame)
    with pytest.raises(DisposeInputError, match="detections name 3 cameras, cameras lists 1"):
        write_predictions(tmp_path / "p.json", [pred], "m", cameras=["a"])
    assert not (tmp_path / "p.json").exists()
    with pytest.raises(DisposeInputError, match="got a dict"):
        write_predictions(tmp_path / "p.json", [{"frame": 0}], "m")
    write_predictions(tmp_path / "p.json", pred, "m", cameras=list(frame.cameras.names))  # one frame's prediction
    assert [p.frame for p in read_predictions(tmp_path / "p.json")] == [frame.index]


def test_run_method_takes_any_iterable_and_checks_the_batch_size(frame):
    from dispose.pipeline.methods import make_method
    from dispose.pipeline.run import run_method
    method = make_method("triangulate")
    preds, _ = run_method(method, (f for f in [frame]), progress=False)
    assert len(preds) == 1
    for bad in (0, -2, 1.5, True):
        with pytest.raises(DisposeInputError, match="batch_frames"):
            run_method(method, [frame], progress=False, batch_frames=bad)


@pytest.mark.parametrize("name", ["triangulate", "compose", "mvpose", "dispose-stage1"])
def test_every_method_says_once_that_one_camera_is_too_few(frame, name):
    import warnings
    from dispose.pipeline.methods import make_method
    one = Frame(index=0, cameras=frame.cameras.subset([0]), views=frame.views[:1])
    method = make_method(name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert method(one).poses.shape[0] == 0 and method(one).poses.shape[0] == 0
    assert sum("no method can triangulate a person from a single view" in str(w.message) for w in caught) == 1


def test_warnings_name_the_callers_line_however_deep_they_are_raised(frame, tmp_path):
    import warnings
    from dispose.data.calibration import read_native_calibration, write_native_calibration
    from dispose.geometry import Cameras
    from dispose.pipeline.methods import make_method
    c = frame.cameras
    K = c.K.clone()
    K[:, 0, 2], K[:, 1, 2] = 960.0, 540.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_native_calibration(Cameras.create(K, c.R, c.t, image_size=(1080, 1920)), tmp_path / "c.json")
    with pytest.warns(UserWarning, match=r"given as \[height, width\]") as caught:
        read_native_calibration(tmp_path / "c.json")  # raised in Cameras.create, two calls down
    assert caught[0].filename == __file__
    one = Frame(index=0, cameras=frame.cameras.subset([0]), views=frame.views[:1])
    for name in ("mvpose", "mvpose+stage2"):
        with pytest.warns(UserWarning, match="no method can triangulate") as caught:
            make_method(name)(one)
        assert caught[0].filename == __file__
    with pytest.warns(UserWarning, match="no image size given") as caught:
        Cameras.create(frame.cameras.K, frame.cameras.R, frame.cameras.t)
    assert caught[0].filename == __file__


def test_keypoints_of_downscaled_images_are_hinted_at():
    from dataclasses import replace as dc_replace

    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.data.user_detections import extent_hint
    frames = generate_frames(SceneConfig(num_people=(4, 4), num_views=3, seed=3), 6)
    assert extent_hint(frames) == ""
    def halved(v):
        poses = np.array(v.poses, copy=True)
        poses[..., :2] *= 0.5
        return dc_replace(v, poses=poses)
    half = [dc_replace(f, views=tuple(halved(v) for v in f.views)) for f in frames]
    assert "downscaled images" in extent_hint(half)
    assert extent_hint(half[:1]) == ""  # too few detections to tell
