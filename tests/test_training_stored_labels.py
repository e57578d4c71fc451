"""A recording labelled once by `dispose pseudo-label --calibration --detections`, then trained on with --pseudo-labels."""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch
import yaml

from dispose.cli.main import build_parser
from dispose.cli.pseudo_label import run as label_run
from dispose.cli.train import run as train_run
from dispose.cli.train import stage1_config, stage2_config
from dispose.data.recording import RecordingConfig, load_recording
from dispose.errors import DisposeInputError
from dispose.solvers.pseudo_label_format import read_pseudo_labels
from dispose.solvers.pseudo_labels import PseudoLabelConfig, label_frame
from dispose.training.recorded_labels import load_labelled_recording, stored_labels
from dispose.training.stage1 import build_cache, make_solver
from dispose.training.stage2 import PseudoLabelSource
from test_training_recording import STAGE1_CFG, STAGE2_CFG, _args, _config_file, _recording

pytestmark = pytest.mark.usefixtures("one_thread")


def _label(tmp_path, calib, dets, *extra, out="labels"):
    """`dispose pseudo-label --calibration calib --detections dets --out tmp_path/out extra...`."""
    argv = ["pseudo-label", "--calibration", str(calib), "--detections", str(dets), "--out", str(tmp_path / out),
            *extra]
    assert label_run(build_parser().parse_args(argv)) == 0
    return tmp_path / out


def _rec(calib, dets, labels="", **kw) -> RecordingConfig:
    return RecordingConfig(str(calib), str(dets), pseudo_labels=str(labels) if labels else "", **kw)


def test_pseudo_label_cli_labels_a_recording_with_its_own_frame_indices(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=5)
    labels = read_pseudo_labels(_label(tmp_path, calib, dets, "--frames", "1:4"))
    assert labels.frame_index.tolist() == [1, 2, 3]
    run = labels.config["run"]
    assert run["dataset"] == "recording" and run["data"]["detections"] == str(dets.resolve())
    assert "recording: 3 frames" in capsys.readouterr().out
    labels = read_pseudo_labels(_label(tmp_path, calib, dets, "--frames", "0:5"))  # resume adds 0 and 4
    assert sorted(labels.frame_index.tolist()) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("extra, field", [
    (["--data", "synthetic"], "--data"),
    (["--simulate-detections", "3"], "--simulate-detections"),
    (["--dataset", "shelf"], "--dataset"),
])
def test_pseudo_label_cli_recording_flag_errors(tmp_path, extra, field):
    calib, dets = _recording(tmp_path, frames=1)
    with pytest.raises(DisposeInputError) as e:
        _label(tmp_path, calib, dets, *extra)
    assert e.value.field == field
    argv = ["pseudo-label", "--calibration", str(calib), "--out", str(tmp_path / "x")]
    with pytest.raises(DisposeInputError) as e:
        label_run(build_parser().parse_args(argv))
    assert e.value.field == "--detections"
    with pytest.raises(DisposeInputError) as e:
        label_run(build_parser().parse_args(["pseudo-label", "--out", str(tmp_path / "x")]))
    assert e.value.field == "--data"


def test_pseudo_label_cli_refuses_to_resume_with_other_detections(tmp_path):
    calib, dets = _recording(tmp_path, frames=2)
    _label(tmp_path, calib, dets)
    other = tmp_path / "other"
    other.mkdir()
    _, dets2 = _recording(other, frames=2)
    with pytest.raises(DisposeInputError, match="other settings") as e:
        _label(tmp_path, calib, dets2, "--frames", "0:2")
    assert e.value.field == "--detections"


def test_stage1_cache_from_stored_labels_equals_the_solvers(tmp_path):
    """Oracle: the stored correspondences give the very hyperedge labels the trainer's own solver gives."""
    calib, dets = _recording(tmp_path, frames=4)
    labels = _label(tmp_path, calib, dets)
    args = _args(tmp_path, config=_config_file(tmp_path, STAGE1_CFG, "c1.yaml"), calibration=str(calib),
                 detections=str(dets))
    cfg = stage1_config(args)
    inline, _ = build_cache(cfg, progress=False)
    stored, _ = build_cache(replace(cfg, data=replace(cfg.data, recording=replace(cfg.data.recording,
                                                                                  pseudo_labels=str(labels)))),
                            progress=False)
    assert len(inline) == len(stored) == 3
    for a, b in zip(inline, stored):
        assert torch.equal(a.rows, b.rows) and torch.equal(a.graph.edges, b.graph.edges)
        assert a.rows.shape[0] >= 1


def test_stage2_labels_from_the_folder_equal_label_frame(tmp_path):
    calib, dets = _recording(tmp_path, frames=3)
    labels = _label(tmp_path, calib, dets, "--solver", "mvpose")
    rec = _rec(calib, dets, labels)
    frames = load_labelled_recording(rec)
    for frame, got in zip(frames, stored_labels(rec, frames)):
        want = label_frame(frame, make_solver("mvpose")[0], PseudoLabelConfig())
        assert np.array_equal(got.correspondences, want.correspondences)
        assert np.allclose(got.poses3d, want.poses3d, atol=1e-2)
        assert np.array_equal(got.person_valid, want.person_valid)
        for a, b in zip(got.poses2d, want.poses2d):
            assert np.allclose(a, b, atol=1e-3)
    cfg = stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib), detections=str(dets),
                              pseudo_labels=str(labels)))
    source = PseudoLabelSource(cfg)
    assert sorted(source._labels) == [0, 1, 2]  # every frame's label is the stored one, none computed
    assert source.sample(np.random.default_rng(0)).keypoints.shape[1] == 4


def test_only_labelled_frames_are_trained_on(tmp_path):
    calib, dets = _recording(tmp_path, frames=6)
    labels = _label(tmp_path, calib, dets, "--frames", "2:5")
    assert [f.index for f in load_labelled_recording(_rec(calib, dets, labels))] == [2, 3, 4]
    assert [f.index for f in load_labelled_recording(_rec(calib, dets, labels, frames=(3, 6)))] == [3, 4]
    with pytest.raises(DisposeInputError, match="no frame with detections in frames 0:2 has stored") as e:
        load_labelled_recording(_rec(calib, dets, labels, frames=(0, 2)))
    assert e.value.field == "--pseudo-labels"
    frames = load_recording(_rec(calib, dets))
    with pytest.raises(DisposeInputError, match="frame 0 has no stored pseudo-labels"):
        stored_labels(_rec(calib, dets, labels), frames)


def test_labels_of_other_detections_or_another_rig_are_refused(tmp_path):
    calib, dets = _recording(tmp_path, frames=2)
    labels = _label(tmp_path, calib, dets)
    other = tmp_path / "other"
    other.mkdir()
    from coco_helpers import p15_to_coco
    from dispose.data.calibration import write_native_calibration
    from dispose.data.coco import write_coco_detections
    from dispose.data.synthetic import SceneConfig, generate_frames
    fr = generate_frames(SceneConfig(num_people=(3, 3), num_views=4, seed=5), 2)  # 3 people, not 2
    write_coco_detections(other / "dets", fr[0].cameras.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in fr})
    rec = _rec(calib, other / "dets", labels)
    with pytest.warns(UserWarning, match="were made from the detections"):
        with pytest.raises(DisposeInputError, match="frame 0, camera .*: the pseudo-labels hold 2 detections, "
                                                    "the recording 3") as e:
            stored_labels(rec, load_recording(rec))
    assert e.value.field == "--pseudo-labels"
    fr3 = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=5), 1)
    write_native_calibration(fr3[0].cameras, other / "calib3.json")
    write_coco_detections(other / "dets3", fr3[0].cameras.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in fr3})
    rec3 = _rec(other / "calib3.json", other / "dets3", labels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DisposeInputError, match="4 cameras, the calibration 3") as e:
            stored_labels(rec3, load_recording(rec3))
    assert e.value.field == "num_views"


def test_cli_train_both_stages_on_stored_labels_and_resume_keeps_them(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=3)
    labels = _label(tmp_path, calib, dets)
    args = _args(tmp_path, config=_config_file(tmp_path, STAGE1_CFG, "c1.yaml"), steps=2, calibration=str(calib),
                 detections=str(dets), pseudo_labels=str(labels))
    assert train_run(args) == 0
    out = capsys.readouterr().out
    assert f"stored pseudo labels from {labels.resolve()} (made by compose)" in out
    saved = yaml.safe_load((tmp_path / "run" / "checkpoints" / "step_00000002" / "config.yaml").read_text())
    assert saved["data"]["recording"]["pseudo_labels"] == str(labels.resolve())
    resumed = stage1_config(_args(tmp_path, resume=True, steps=3))  # left out: the run keeps its labels
    assert resumed.data.recording.pseudo_labels == str(labels.resolve())
    other = _label(tmp_path, calib, dets, "--solver", "mvpose", out="labels_mvpose")
    with pytest.raises(DisposeInputError, match="data.recording.pseudo_labels"):
        stage1_config(_args(tmp_path, resume=True, steps=3, pseudo_labels=str(other)))
    args2 = _args(tmp_path, stage="stage2", out=str(tmp_path / "run2"), steps=1, calibration=str(calib),
                  detections=str(dets), pseudo_labels=str(other),
                  config=_config_file(tmp_path, STAGE2_CFG, "c2.yaml"))
    assert train_run(args2) == 0
    assert "(made by mvpose)" in capsys.readouterr().out


def test_pseudo_labels_flag_errors(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    with pytest.raises(DisposeInputError) as e:
        train_run(_args(tmp_path, steps=1, pseudo_labels=str(tmp_path)))
    assert e.value.field == "--pseudo-labels" and "applies to training on a recording" in str(e.value)
    with pytest.raises(DisposeInputError, match="not a pseudo-label folder") as e:
        train_run(_args(tmp_path, steps=1, calibration=str(calib), detections=str(dets), pseudo_labels=str(dets)))
    assert e.value.field == "--pseudo-labels"
    with pytest.raises(DisposeInputError, match="need the recording"):
        RecordingConfig(pseudo_labels="x")
    assert not (tmp_path / "run").exists()


def test_stage2_warns_when_the_folder_used_other_label_settings(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    labels = _label(tmp_path, calib, dets)
    cfg = stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib), detections=str(dets),
                              pseudo_labels=str(labels)))
    pl = cfg.pseudo_labels
    cfg = replace(cfg, pseudo_labels=replace(pl, triangulation=replace(pl.triangulation, dropout_threshold_px=64.0)))
    with pytest.warns(UserWarning, match="dropout_threshold_px = 16.0, the run's config has 64.0"):
        PseudoLabelSource(cfg)
