"""Training on a user's own recording (calibration + detections, no ground truth): both stages and the CLI."""
from __future__ import annotations

import argparse
from dataclasses import replace

import pytest
import yaml

from dispose.cli.train import run as cli_run
from dispose.cli.train import stage1_config, stage2_config
from dispose.cli.train_config import recording_config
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
    base = dict(stage="stage1", out=str(tmp_path / "run") if tmp_path is not None else "run", config=None, steps=None, seed=None, rig=None,
                resume=False, oracle_labels=False, calibration=None, detections=None, frames=None, init=None,
                roots=None, synthetic_share=None, pseudo_labels=None)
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
    with pytest.raises(DisposeInputError, match=r"no frame with detections in --frames 10:20 \(the files hold "
                                                r"frames 0..5\)") as e:
        load_recording(RecordingConfig(str(calib), str(dets), frames=(10, 20)))
    assert e.value.field == "--frames"


def test_recording_without_image_sizes_is_refused(data_root):
    shelf = data_root / "shelf"
    rec = RecordingConfig(calibration=str(shelf / "calibration_shelf.json"), detections=str(shelf / "openpose_body25"))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "estimating it ... --image-size" warning before the refusal
        with pytest.raises(DisposeInputError, match="no image sizes") as e:
            load_recording(rec)
    assert e.value.field == "--image-size" and "--image-size 1032x776" in e.value.fix
    # with the cameras' size (--image-size) the recording loads, in that size
    sized = replace(rec, frames=(0, 3), image_size=(1032, 776))
    frames = load_recording(sized)
    assert len(frames) == 3 and frames[0].cameras.image_size.tolist() == [[1032.0, 776.0]] * 5
    args = _args(None, calibration=rec.calibration, detections=rec.detections, image_size="1032x776")
    assert recording_config(args, RecordingConfig()).image_size == (1032, 776)
    with pytest.raises(DisposeInputError, match="applies to training on a recording"):
        recording_config(_args(None, image_size="1032x776"), RecordingConfig())
    with pytest.raises(DisposeInputError, match="--first-frame applies to training on a recording"):
        recording_config(_args(None, first_frame=300), RecordingConfig())
    numbered = recording_config(argparse.Namespace(**{**vars(args), "first_frame": 300}), RecordingConfig())
    assert numbered.first_frame == 300 and [f.index for f in load_recording(replace(numbered, frames=(300, 302)))] \
        == [300, 301]
    with pytest.raises(DisposeInputError, match="not positive"):
        recording_config(_args(None, calibration=rec.calibration, detections=rec.detections, image_size="0x776"),
                         RecordingConfig())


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


# --------------------------------------------------------------------------- resume keeps the run's settings

def test_resume_keeps_the_recording_and_refuses_changed_settings(tmp_path, capsys):
    calib, dets = _recording(tmp_path, frames=4)
    cfg = _config_file(tmp_path, STAGE1_CFG, "cfg1.yaml")
    rec = dict(calibration=str(calib), detections=str(dets))
    assert cli_run(_args(tmp_path, config=cfg, steps=2, frames="0:3", **rec)) == 0
    # flags left out: the saved recording, frames and model are kept
    resumed = stage1_config(_args(tmp_path, steps=3, resume=True))
    assert resumed.data.recording.detections == str(dets.resolve()) and resumed.data.recording.frames == (0, 3)
    assert resumed.model.denoiser.d_model == 32 and resumed.train.max_steps == 3
    assert cli_run(_args(tmp_path, steps=3, resume=True)) == 0
    assert "trained 1 new step (3 in total)" in capsys.readouterr().out
    for kw, key in (({"frames": "1:3"}, "data.recording.frames"), ({"seed": 5}, "data.seed"),
                    ({"init": "shipped"}, "init_weights")):
        with pytest.raises(DisposeInputError, match="would change the run's settings") as e:
            stage1_config(_args(tmp_path, steps=4, resume=True, **kw))
        assert e.value.field.startswith(key.split(".")[0]) and key in str(e.value)
    # the same command again with --resume is fine
    assert stage1_config(_args(tmp_path, config=cfg, steps=4, frames="0:3", resume=True, **rec)).train.max_steps == 4
    # another existing folder is another recording: refused; the same files moved (the saved path is gone): resumed
    other = tmp_path / "copy"
    other.mkdir()
    (other / "dets").mkdir()
    for f in dets.iterdir():
        (other / "dets" / f.name).write_bytes(f.read_bytes())
    with pytest.raises(DisposeInputError, match="data.recording.detections"):
        stage1_config(_args(tmp_path, steps=4, resume=True, calibration=str(calib), detections=str(other / "dets")))
    dets.rename(tmp_path / "moved")
    (tmp_path / "diff").mkdir()
    _, different = _recording(tmp_path / "diff", frames=2)  # the saved path is gone, but these are other files
    with pytest.raises(DisposeInputError, match="data.recording.detections"):
        stage1_config(_args(tmp_path, steps=4, resume=True, calibration=str(calib), detections=str(different)))
    moved = stage1_config(_args(tmp_path, steps=4, resume=True, calibration=str(calib),
                                detections=str(tmp_path / "moved")))
    assert moved.data.recording.detections == str((tmp_path / "moved").resolve())
    assert "detections moved from" in capsys.readouterr().out
    assert cli_run(_args(tmp_path, steps=4, resume=True, calibration=str(calib), detections=str(tmp_path / "moved"))) \
        == 0
    assert "trained 1 new step (4 in total)" in capsys.readouterr().out


def test_resume_refuses_a_changed_or_missing_recording(tmp_path):
    """The run's digest of the files' names and sizes: a detection file that grew is refused (it trained on
    without a word before), a recording that is gone is named with the flags that find it again."""
    calib, dets = _recording(tmp_path, frames=4)
    cfg = _config_file(tmp_path, STAGE1_CFG, "cfg1.yaml")
    assert cli_run(_args(tmp_path, config=cfg, steps=2, calibration=str(calib), detections=str(dets))) == 0
    assert stage1_config(_args(tmp_path, steps=3, resume=True)).train.max_steps == 3  # unchanged: fine
    first = sorted(dets.iterdir())[0]
    original = first.read_bytes()
    first.write_bytes(original + b"\n")
    with pytest.raises(DisposeInputError, match="files changed since the run started") as e:
        stage1_config(_args(tmp_path, steps=3, resume=True))
    assert e.value.field == "--calibration, --detections"  # the digest cannot tell which
    first.write_bytes(original)
    dets.rename(tmp_path / "elsewhere")
    with pytest.raises(DisposeInputError, match="not at .* any more") as e:
        stage1_config(_args(tmp_path, steps=3, resume=True))
    assert "--calibration and --detections at its new place" in str(e.value)


def test_resume_of_a_fine_tuned_run_needs_no_init(tmp_path):
    args = _args(tmp_path, stage="stage2", config=_config_file(tmp_path, STAGE2_CFG, "cfg2.yaml"), steps=1,
                 init="shipped")
    assert cli_run(args) == 0
    resumed = stage2_config(_args(tmp_path, stage="stage2", steps=2, resume=True))
    assert resumed.init_weights == stage2_config(args).init_weights and resumed.model == stage2_config(args).model
    assert cli_run(_args(tmp_path, stage="stage2", steps=2, resume=True)) == 0


def test_trained_text_for_a_run_with_nothing_left():
    from types import SimpleNamespace

    from dispose.cli.train import trained_text
    assert "already trained: the run has its 4 steps" in trained_text(SimpleNamespace(steps=4, start_step=4))


def test_stage1_cache_notices_changed_recording_files(tmp_path):
    import os

    from dispose.training.stage1 import Stage1TrainConfig, cache_key
    calib, dets = _recording(tmp_path, frames=2)
    cfg = stage1_config(_args(tmp_path, calibration=str(calib), detections=str(dets)))
    assert isinstance(cfg, Stage1TrainConfig)
    before = cache_key(cfg)
    (dets / "notes.md").write_text("a file the reader does not use")
    assert cache_key(cfg) == before
    f = sorted(dets.glob("*.json"))[0]
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert cache_key(cfg) != before


def test_train_all_checks_stage2_data_before_stage1(tmp_path):
    """A recording Stage II cannot use (scores too low for any pseudo person) fails before Stage I trains."""
    import json
    calib, dets = _recording(tmp_path, frames=2)
    for f in dets.iterdir():
        data = json.loads(f.read_text())
        for d in data:
            kp = d["keypoints"]
            d["keypoints"] = [v * 0.01 if i % 3 == 2 else v for i, v in enumerate(kp)]
        f.write_text(json.dumps(data))
    with pytest.raises(DisposeInputError, match="Stage II could not use this recording") as e:
        cli_run(_args(tmp_path, stage="all", steps=1, calibration=str(calib), detections=str(dets)))
    assert "separately" in e.value.fix
    assert not (tmp_path / "run" / "stage1" / "checkpoints").exists()


def test_train_all_checks_the_pose_bank_before_stage1(tmp_path, monkeypatch):
    """Synthetic Stage II scenes take Panoptic poses by default: without the data, `train all` says so before
    Stage I trains (it failed only after it, hours into a default run)."""
    monkeypatch.setenv("DISPOSE_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(DisposeInputError, match="no Panoptic ground truth") as e:
        cli_run(_args(tmp_path, stage="all", steps=1))
    assert e.value.field == "data.bank_sequences" and "procedural" in e.value.fix
    assert not (tmp_path / "run" / "stage1" / "checkpoints").exists()


def test_init_checks_weights_and_stage_before_any_data(tmp_path):
    from dispose.pipeline.learned import resolve_checkpoint
    from dispose.regression.model import resolve_stage2_weights
    bad = tmp_path / "rnd.safetensors"
    bad.write_bytes(b"\x00" * 64)
    _, stage1_yaml = resolve_checkpoint(None)
    (tmp_path / "rnd.yaml").write_text(stage1_yaml.read_text())
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, steps=1, init=str(bad)))
    assert e.value.field == "--init" and not (tmp_path / "run").exists()
    with pytest.raises(DisposeInputError, match="Stage II checkpoint") as e:  # a Stage II file for Stage I
        cli_run(_args(tmp_path, steps=1, init=str(resolve_stage2_weights(None))))
    assert e.value.field == "--init"
    with pytest.raises(DisposeInputError, match="Stage I checkpoint"):  # and the other way round
        cli_run(_args(tmp_path, stage="stage2", steps=1, init=str(resolve_checkpoint(None)[0])))
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, stage="all", steps=1, init=str(tmp_path)))
    assert "`dispose train all` folder" in e.value.fix


def test_recording_text_counts_the_frames_used(tmp_path):
    from dispose.cli.train import recording_text
    from dispose.data.recording import RecordingConfig
    calib, dets = _recording(tmp_path, frames=4)
    rec = RecordingConfig(str(calib), str(dets), frames=(3, 10))
    text = recording_text(rec, load_recording(rec), "compose")
    assert "--frames 3:10, 1 frame (3..3)" in text


def test_changed_keys_names_leaves():
    from dispose.configio import changed_keys
    assert changed_keys({"a": {"b": 1, "c": [1, 2]}, "d": 0}, {"a": {"b": 2, "c": [1, 2]}, "d": 0}) == [("a.b", 1, 2)]


def test_synthetic_share_mixes_synthetic_frames_into_both_stages(tmp_path, rng):
    from dispose.training.stage1 import build_cache
    calib, dets = _recording(tmp_path, frames=3)
    args = _args(tmp_path, config=_config_file(tmp_path, STAGE1_CFG, "cfg1.yaml"), calibration=str(calib),
                 detections=str(dets), synthetic_share=0.5)
    cfg = stage1_config(args)
    assert cfg.data.recording.synthetic_share == 0.5
    cache, _ = build_cache(cfg, progress=False)
    assert len(cache) == 6  # 3 recorded + 3 synthetic
    # Stage II: draws from the recording (4 cameras) and from synthetic rigs (3..8 cameras)
    cfg2 = stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib), detections=str(dets),
                               synthetic_share=0.5))
    source = PseudoLabelSource(cfg2)
    drawn = [source._draw(rng)[0] for _ in range(12)]
    recorded = [f for f in drawn if f.cameras.names == source.frames[0].cameras.names]
    assert 0 < len(recorded) < len(drawn)
    for bad in (1.0, -0.1):
        with pytest.raises(DisposeInputError) as e:
            stage1_config(_args(tmp_path, calibration=str(calib), detections=str(dets), synthetic_share=bad))
        assert e.value.field == "--synthetic-share"
    with pytest.raises(DisposeInputError) as e:
        stage1_config(_args(tmp_path, synthetic_share=0.5))
    assert e.value.field == "--synthetic-share"


def test_review_fixes_messages_caps_and_all_resume(tmp_path, capsys):
    from dispose.cli.train import recording_text
    from dispose.data.recording import RecordingConfig
    from dispose.training.stage1 import build_cache
    calib, dets = _recording(tmp_path, frames=3)
    rec = RecordingConfig(str(calib), str(dets), synthetic_share=0.9999)
    assert "plus 5 synthetic frames" in recording_text(rec, load_recording(rec), "compose", synthetic_cap=5)
    assert "in 99.99 % of the draws" in recording_text(rec, load_recording(rec), "compose")
    cfg = stage1_config(_args(tmp_path, config=_config_file(tmp_path, dict(STAGE1_CFG, data={
        "val_frames": 1, "cache_frames": 4, "recording": {"max_frames": 3}}), "c.yaml"),
        calibration=str(calib), detections=str(dets), synthetic_share=0.9999))
    assert len(build_cache(cfg, progress=False)[0]) == 3 + 4  # synthetic capped at cache_frames
    # one clean --init error, with train's own fix
    with pytest.raises(DisposeInputError) as e:
        cli_run(_args(tmp_path, steps=1, init=str(tmp_path / "nowhere")))
    assert str(e.value).count("(fix:") == 1 and "leave --init out" not in str(e.value)
    # a Stage I run folder where Stage II is expected
    run1 = tmp_path / "r1"
    small = dict(STAGE1_CFG, data={"val_frames": 1, "cache_frames": 2, "views": [3, 3], "people": [1, 2]})
    assert cli_run(_args(tmp_path, out=str(run1), config=_config_file(tmp_path, small, "s1.yaml"), steps=1)) == 0
    with pytest.raises(DisposeInputError, match="Stage I run folder"):
        cli_run(_args(tmp_path, stage="stage2", out=str(tmp_path / "r2"), steps=1, init=str(run1)))


def test_train_all_resume_keeps_the_recording_for_a_stage2_that_never_saved(tmp_path, capsys):
    import shutil
    calib, dets = _recording(tmp_path, frames=3)
    run = tmp_path / "all"
    args = _args(tmp_path, stage="all", out=str(run), steps=1, calibration=str(calib), detections=str(dets))
    assert cli_run(args) == 0
    shutil.rmtree(run / "stage2")  # as after a crash early in Stage II
    capsys.readouterr()
    assert cli_run(_args(tmp_path, stage="all", out=str(run), steps=2, resume=True)) == 0
    out = capsys.readouterr().out
    assert out.count("training on the recording") == 2
    saved = yaml.safe_load((run / "stage2" / "checkpoints" / "step_00000002" / "config.yaml").read_text())
    assert saved["data"]["recording"]["detections"] == str(dets.resolve())


def test_resume_of_a_missing_run_says_so_and_of_the_other_stage_is_refused(tmp_path, capsys):
    from dispose.cli.train import check_out
    check_out(tmp_path / "typo", resume=True)
    assert "does not exist, so there is nothing to resume: starting a new run there" in capsys.readouterr().out
    cli_run(_args(tmp_path, stage="stage2", config=_config_file(tmp_path, STAGE2_CFG, "c2.yaml"), steps=1))
    with pytest.raises(DisposeInputError, match="this is a stage2 run, not a stage1 one") as e:
        stage1_config(_args(tmp_path, resume=True))
    assert e.value.field == "--out" and "dispose train stage2" in e.value.fix
    with pytest.raises(DisposeInputError, match="one-stage run folder"):  # would nest stage1/ and stage2/ inside it
        cli_run(_args(tmp_path, stage="all", resume=True))


def test_a_frame_range_outside_body25_files_names_their_numbering(data_root):
    import warnings

    from dispose.data.recording import RecordingConfig, load_recording
    shelf = data_root / "shelf"
    cfg = RecordingConfig(calibration=str(shelf / "calibration_shelf.json"), detections=str(shelf / "openpose_body25"),
                          image_size=(1032, 776), frames=(300, 330))
    with pytest.warns(UserWarning, match=r"--frames 300:330: 1 of its 30 frames have detections \(300..300\); "
                                         "BODY25 files number their lines from 0, or from --first-frame"):
        assert len(load_recording(cfg)) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numbered as the files are: every frame has detections, no note
        assert len(load_recording(replace(cfg, first_frame=300))) == 30
    with pytest.raises(DisposeInputError, match=r"no frame with detections in --frames 400:430 \(the files hold "
                                                r"frames 0..300\)") as e:
        load_recording(replace(cfg, frames=(400, 430)))
    assert "--first-frame" in str(e.value) and e.value.field == "--frames"
