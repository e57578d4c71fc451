"""Training on a user's own recording (calibration + detections, no ground truth): both stages and the CLI."""
from __future__ import annotations

import argparse

import pytest
import yaml

from dispose.cli.train import run as cli_run
from dispose.cli.train import stage1_config, stage2_config
from dispose.data.recording import TO_THE_END, RecordingConfig, evenly_spaced, load_recording
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.training.stage2 import PseudoLabelSource, Stage2TrainConfig

pytestmark = pytest.mark.usefixtures("one_thread")

STAGE1_CFG = {"model": {"node_features": {"d_model": 32}, "denoiser": {"node_in_dim": 32, "d_model": 32}},
              "data": {"val_frames": 1, "recording": {"max_frames": 3}},
              "train": {"batch_size": 2, "log_every": 1, "ckpt_every": 2, "eval_every": 2}}
STAGE2_CFG = {"augment": {"num_slots": 2},
              "train": {"batch_size": 1, "log_every": 1, "ckpt_every": 1, "eval_every": 0, "plot_curves": False,
                        "device": "cpu", "optim": {"warmup_steps": 1}}}


def _args(tmp_path, **kw):
    base = dict(stage="stage1", out=str(tmp_path / "run"), config=None, steps=None, seed=None, rig=None,
                resume=False, oracle_labels=False, calibration=None, detections=None, frames=None, init=None, roots=None)
    return argparse.Namespace(**{**base, **kw})


def _recording(tmp_path, frames=4):
    """A user's recording: native calibration + COCO files of synthetic frames (no ground truth kept)."""
    from coco_helpers import p15_to_coco
    from dispose.data.calibration import write_native_calibration
    from dispose.data.coco import write_coco_detections
    fr = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=5), frames)
    write_native_calibration(fr[0].cameras, tmp_path / "calib.json")
    write_coco_detections(tmp_path / "dets", fr[0].cameras.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in fr})
    return tmp_path / "calib.json", tmp_path / "dets"


def _config_file(tmp_path, cfg, name):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg))
    return str(path)


def test_evenly_spaced_keeps_first_and_last():
    assert evenly_spaced(10, 3).tolist() == [0, 4, 9] or evenly_spaced(10, 3).tolist() == [0, 5, 9]
    assert evenly_spaced(3, 10).tolist() == [0, 1, 2]
    assert evenly_spaced(1, 1).tolist() == [0]


def test_recording_config_checks():
    assert not RecordingConfig().enabled
    with pytest.raises(DisposeInputError, match="both a calibration and detections") as e:
        RecordingConfig(calibration="c.json")
    assert e.value.field == "data.recording.detections"
    for bad in ((-1, 5), (4, 4), (5, 2)):
        with pytest.raises(DisposeInputError, match="frame range") as e:
            RecordingConfig(calibration="c", detections="d", frames=bad)
        assert e.value.field == "data.recording.frames"
    with pytest.raises(DisposeInputError, match="max_frames"):
        RecordingConfig(calibration="c", detections="d", max_frames=0)


def test_load_recording_frame_range_and_limit(tmp_path):
    calib, dets = _recording(tmp_path, frames=6)
    all_frames = load_recording(RecordingConfig(str(calib), str(dets)))
    assert [f.index for f in all_frames] == list(range(6))
    assert all(f.gt is None for f in all_frames)  # a recording has no ground truth
    some = load_recording(RecordingConfig(str(calib), str(dets), frames=(2, 5), max_frames=2))
    assert [f.index for f in some] == [2, 4]
    assert [f.index for f in load_recording(RecordingConfig(str(calib), str(dets), frames=(3, TO_THE_END)))] == [3, 4, 5]
    with pytest.raises(DisposeInputError, match="no frames with detections in frames 10:20") as e:
        load_recording(RecordingConfig(str(calib), str(dets), frames=(10, 20)))
    assert e.value.field == "--detections"


def test_recording_without_image_sizes_is_refused(data_root):
    shelf = data_root / "shelf"
    rec = RecordingConfig(calibration=str(shelf / "calibration_shelf.json"), detections=str(shelf / "openpose_body25"))
    with pytest.raises(DisposeInputError, match="no image sizes") as e:
        load_recording(rec)
    assert e.value.field == "--calibration"


def test_cli_train_stage1_on_a_recording(tmp_path, capsys):
    calib, dets = _recording(tmp_path)
    args = _args(tmp_path, config=_config_file(tmp_path, STAGE1_CFG, "cfg1.yaml"), steps=2,
                 calibration=str(calib), detections=str(dets), frames="1:4")
    assert cli_run(args) == 0
    assert "training on the recording" in capsys.readouterr().out
    saved = yaml.safe_load((tmp_path / "run" / "checkpoints" / "step_00000002" / "config.yaml").read_text())
    rec = saved["data"]["recording"]
    assert rec["calibration"] == str(calib.resolve()) and rec["detections"] == str(dets.resolve())
    assert rec["frames"] == [1, 4] and rec["max_frames"] == 3
    frames = load_recording(stage1_config(args).data.recording)
    assert [f.index for f in frames] == [1, 2, 3] and frames[0].cameras.names == tuple(
        c["name"] for c in yaml.safe_load(calib.read_text())["cameras"])  # the rig's own cameras


def test_cli_train_stage2_on_a_recording(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=3)
    args = _args(tmp_path, stage="stage2", config=_config_file(tmp_path, STAGE2_CFG, "cfg2.yaml"), steps=2,
                 calibration=str(calib), detections=str(dets), frames="0:2")
    assert cli_run(args) == 0
    out = capsys.readouterr().out
    assert "training on the recording" in out and "frames 0:2" in out
    run = tmp_path / "run"
    assert (run / "model.safetensors").is_file()
    saved = yaml.safe_load((run / "checkpoints" / "step_00000002" / "config.yaml").read_text())
    assert saved["data"]["recording"]["detections"] == str(dets.resolve())
    assert saved["data"]["recording"]["frames"] == [0, 2]


def test_stage2_source_draws_only_the_recordings_frames(tmp_path, rng):
    calib, dets = _recording(tmp_path, frames=4)
    cfg = stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib), detections=str(dets), frames="1:3"))
    source = PseudoLabelSource(cfg)
    assert [f.index for f in source.frames] == [1, 2]
    sample = source.sample(rng)
    assert sample.keypoints.shape[1] == 4  # the recording's 4 cameras
    assert set(source._labels) <= {0, 1}  # pseudo-labels cached per recorded frame


@pytest.mark.parametrize("kw, field", [
    ({"calibration": "calib.json"}, "--detections"),
    ({"detections": "dets"}, "--calibration"),
    ({"calibration": "missing.json", "detections": "dets"}, "--calibration"),
    ({"stage": "stage2", "calibration": "calib.json", "detections": "missing"}, "--detections"),
    ({"frames": "0:2"}, "--frames"),
    ({"calibration": "calib.json", "detections": "dets", "frames": "3:1"}, "--frames"),
    ({"stage": "all", "calibration": "calib.json", "detections": "dets", "frames": "x"}, "--frames"),
])
def test_cli_recording_flag_errors(tmp_path, kw, field):
    _recording(tmp_path, frames=1)
    kw = {k: (str(tmp_path / v) if k in ("calibration", "detections") else v) for k, v in kw.items()}
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, steps=1, **kw))
    assert e.value.field == field
    assert not (tmp_path / "run").exists()


def test_stage2_default_config_trains_on_synthetic_scenes():
    assert not Stage2TrainConfig().data.recording.enabled


def test_cli_init_fine_tunes_the_shipped_stage2(tmp_path, capsys):
    from dispose.regression.model import load_stage2, resolve_stage2_weights
    from dispose.training.checkpoint import read_safetensors
    args = _args(tmp_path, stage="stage2", config=_config_file(tmp_path, STAGE2_CFG, "cfg2.yaml"), steps=1,
                 init="shipped")
    cfg = stage2_config(args)
    shipped = resolve_stage2_weights(None)
    assert cfg.init_weights == str(shipped.resolve()) and cfg.model == load_stage2(None).cfg
    assert cli_run(args) == 0
    assert "fine-tuning from" in capsys.readouterr().out
    saved = yaml.safe_load((tmp_path / "run" / "checkpoints" / "step_00000001" / "config.yaml").read_text())
    assert saved["init_weights"] == str(shipped.resolve())
    # one small Adam step away from the shipped weights, not a fresh random init
    before, after = read_safetensors(shipped), read_safetensors(tmp_path / "run" / "model.safetensors")
    rel = [float((after[k] - before[k]).norm() / (before[k].norm() + 1e-12)) for k in before if before[k].numel() > 100]
    assert max(rel) < 0.2 and min(rel) >= 0.0


def test_cli_init_stage1_takes_the_checkpoint_model_config(tmp_path):
    from dispose.pipeline.learned import load_stage1, resolve_checkpoint
    cfg = stage1_config(_args(tmp_path, init="shipped", config=_config_file(tmp_path, STAGE1_CFG, "cfg1.yaml")))
    assert cfg.model == load_stage1(None).cfg  # the config file's width 32 is replaced by the checkpoint's
    assert cfg.init_weights == str(resolve_checkpoint(None)[0].resolve())


@pytest.mark.parametrize("stage", ["stage1", "stage2", "all"])
def test_cli_bad_init_is_refused_before_training(tmp_path, stage):
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, stage=stage, steps=1, init=str(tmp_path / "nowhere")))
    assert e.value.field == "--init"
    assert not (tmp_path / "run").exists()


def test_cli_stage2_roots_from_stage1(tmp_path, capsys):
    """``--roots stage1`` (the paper's coupling) trains Stage II on the shipped Stage I's roots."""
    from dispose.pipeline.learned import resolve_checkpoint
    cfg = dict(STAGE2_CFG, data={"views": [3, 3], "num_people": [1, 2]})
    args = _args(tmp_path, stage="stage2", config=_config_file(tmp_path, cfg, "cfg2.yaml"), steps=1, roots="stage1")
    assert stage2_config(args).root_source == "stage1"
    assert cli_run(args) == 0
    assert "Stage II roots from Stage I" in capsys.readouterr().out
    saved = yaml.safe_load((tmp_path / "run" / "checkpoints" / "step_00000001" / "config.yaml").read_text())
    assert saved["root_source"] == "stage1"
    assert saved["stage1_checkpoint"] == str(resolve_checkpoint(None)[0].resolve())
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, stage="stage1", out=str(tmp_path / "s1"), steps=1, roots="stage1"))
    assert e.value.field == "--roots"


def test_stage1_roots_fn_gives_finite_roots_near_the_people():
    import numpy as np
    from dispose.pipeline.learned import stage1_roots_fn
    frame = generate_frames(SceneConfig(num_people=(3, 3), num_views=5, seed=3), 1)[0]
    roots = stage1_roots_fn(None)(frame)
    assert roots.ndim == 2 and roots.shape[1] == 3 and np.isfinite(roots).all()
    gt = frame.gt.poses[:, 2, :3]  # Panoptic-15 mid-hip, mm
    dist = np.linalg.norm(gt[:, None] - roots[None], axis=-1).min(1)
    assert len(roots) >= 2 and (dist < 200).sum() >= 2
