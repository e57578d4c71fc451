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
    with pytest.warns(UserWarning, match="3 of the 6 frames with detections in the range have no stored"):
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
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning that the counts agree before the error that they do not
        with pytest.raises(DisposeInputError, match="frame 0, camera .*: the pseudo-labels hold 2 detections, "
                                                    "the recording 3") as e:
            stored_labels(rec, load_recording(rec))
    assert e.value.field == "--pseudo-labels"
    import shutil
    shutil.copytree(dets, other / "copy")  # same detections in another folder: counts agree, a warning
    rec_copy = _rec(calib, other / "copy", labels)
    with pytest.warns(UserWarning, match="were made from the detections"):
        assert len(stored_labels(rec_copy, load_recording(rec_copy))) == 2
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


def test_detections_edited_after_labelling_warn_in_training_and_refuse_a_resume(tmp_path):
    import json
    import os
    calib, dets = _recording(tmp_path, frames=2)
    labels = _label(tmp_path, calib, dets, "--frames", "0:1")
    rec = _rec(calib, dets, labels, frames=(0, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        stored_labels(rec, load_recording(rec))  # unchanged files: no warning
        (dets / "README.txt").write_text("notes of the recording: a file the reader does not use")
        stored_labels(rec, load_recording(rec))  # ... also after a file that no camera reads was added
    # the resume of the labelling too counts only the detection files it reads
    assert read_pseudo_labels(_label(tmp_path, calib, dets, "--frames", "0:1")).frame_index.size == 1
    f = sorted(dets.glob("*.json"))[0]
    data = json.loads(f.read_text())
    for ann in data["annotations"] if isinstance(data, dict) else data:
        ann["keypoints"] = [v + 80.0 if i % 3 == 0 else v for i, v in enumerate(ann["keypoints"])]
    f.write_text(json.dumps(data))
    os.utime(f, ns=(f.stat().st_atime_ns, f.stat().st_mtime_ns + 10**9))
    with pytest.warns(UserWarning, match="files changed since"):
        stored_labels(rec, load_recording(rec))
    with pytest.raises(DisposeInputError, match="files changed since its frames were labelled") as e:
        _label(tmp_path, calib, dets, "--frames", "0:2")
    assert e.value.field == "--detections" and "--no-resume" in e.value.fix
    assert read_pseudo_labels(_label(tmp_path, calib, dets, "--frames", "0:2", "--no-resume")).frame_index.size == 2
    # a changed calibration is named as such
    calib.write_text(calib.read_text() + " ")
    with pytest.raises(DisposeInputError, match="calibration changed") as e:
        _label(tmp_path, calib, dets, "--frames", "0:2")
    assert e.value.field == "--calibration"


def test_resume_refuses_labels_that_changed_or_vanished(tmp_path):
    calib, dets = _recording(tmp_path, frames=3)
    labels = _label(tmp_path, calib, dets, "--frames", "0:2")
    args = _args(tmp_path, stage="stage2", config=_config_file(tmp_path, STAGE2_CFG, "c2.yaml"), steps=1,
                 calibration=str(calib), detections=str(dets), pseudo_labels=str(labels))
    assert train_run(args) == 0
    saved = yaml.safe_load((tmp_path / "run" / "checkpoints" / "step_00000001" / "config.yaml").read_text())
    assert len(saved["data"]["recording"]["pseudo_labels_digest"]) == 16
    stage2_config(_args(tmp_path, stage="stage2", resume=True, steps=2))  # same labels: fine
    _label(tmp_path, calib, dets, "--frames", "0:3")  # frame 2 added to the folder
    with pytest.raises(DisposeInputError, match="changed since the run started") as e:
        stage2_config(_args(tmp_path, stage="stage2", resume=True, steps=2))
    assert e.value.field == "data.recording.pseudo_labels"
    labels.rename(tmp_path / "moved")
    with pytest.raises(DisposeInputError, match="which are gone") as e:
        stage2_config(_args(tmp_path, stage="stage2", resume=True, steps=2))
    assert "another --out" in e.value.fix


def test_damaged_label_folders_are_clear_errors_and_no_resume_repairs_them(tmp_path):
    calib, dets = _recording(tmp_path, frames=2)
    labels = _label(tmp_path, calib, dets)
    chunk = labels / "chunk_000000.npz"
    assert oct(chunk.stat().st_mode & 0o777) == oct(0o666 & ~_umask())  # not owner-only
    chunk.write_bytes(chunk.read_bytes()[:500])
    for call in (lambda: read_pseudo_labels(labels), lambda: _label(tmp_path, calib, dets)):
        with pytest.raises(DisposeInputError, match="unreadable chunk") as e:
            call()
        assert e.value.file == str(chunk) and "--no-resume" in e.value.fix
    chunk.unlink()
    with pytest.raises(DisposeInputError, match="missing") as e:
        _label(tmp_path, calib, dets)
    assert "--no-resume" in e.value.fix
    assert read_pseudo_labels(_label(tmp_path, calib, dets, "--no-resume")).frame_index.size == 2


def test_no_resume_relabels_a_folder_of_another_rig(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    labels = _label(tmp_path, calib, dets)
    other = tmp_path / "three"
    other.mkdir()
    from coco_helpers import p15_to_coco
    from dispose.data.calibration import write_native_calibration
    from dispose.data.coco import write_coco_detections
    from dispose.data.synthetic import SceneConfig, generate_frames
    fr = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=5), 1)
    write_native_calibration(fr[0].cameras, other / "calib.json")
    write_coco_detections(other / "dets", fr[0].cameras.names, {0: [p15_to_coco(v.poses) for v in fr[0].views]})
    with pytest.raises(DisposeInputError, match="--no-resume"):
        _label(tmp_path, other / "calib.json", other / "dets")
    assert read_pseudo_labels(_label(tmp_path, other / "calib.json", other / "dets", "--no-resume")).num_views == 3
    assert labels.is_dir()


def _umask() -> int:
    import os
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_interrupted_labelling_keeps_its_frames_and_says_so(tmp_path):
    from dispose.solvers.pseudo_labels import LabellingInterrupted, generate_pseudo_labels
    from dispose.solvers.registry import make_solver as registry_solver
    calib, dets = _recording(tmp_path, frames=4)
    frames = load_recording(_rec(calib, dets))
    solve, calls = registry_solver("mvpose"), []

    def stop_at_third(cams, views):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return solve(cams, views)
    with pytest.raises(LabellingInterrupted, match="2 labelled frames saved in .*run the same command"):
        generate_pseudo_labels(frames, stop_at_third, tmp_path / "lab", progress=False)
    assert read_pseudo_labels(tmp_path / "lab").frame_index.tolist() == [0, 1]


def test_sigterm_stops_a_command_like_ctrl_c():
    import os
    import signal
    import threading
    from dispose.cli.main import _sigterm_as_interrupt
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signals need the main thread")
    import time
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        with _sigterm_as_interrupt():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(2.0)  # the handler runs before this returns
    assert signal.getsignal(signal.SIGTERM) == before


def test_mixed_synthetic_frames_warn_about_another_solver(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    labels = _label(tmp_path, calib, dets, "--solver", "mvpose")
    base = dict(stage="stage2", calibration=str(calib), detections=str(dets), pseudo_labels=str(labels))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PseudoLabelSource(stage2_config(_args(tmp_path, **base)))  # no synthetic frames: nothing to say
    with pytest.warns(UserWarning, match="made by mvpose, the run's synthetic frames are labelled by compose"):
        PseudoLabelSource(stage2_config(_args(tmp_path, synthetic_share=0.5, **base)))


def test_pseudo_label_out_must_be_new_empty_or_labels_and_outside_the_inputs(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("x")
    with pytest.raises(DisposeInputError, match="holds other files") as e:
        _label(tmp_path, calib, dets, out="busy")
    assert e.value.field == "--out"
    with pytest.raises(DisposeInputError, match="would write into the input"):
        _label(tmp_path, calib, dets, out="dets/labels")
    (tmp_path / "empty").mkdir()
    _label(tmp_path, calib, dets, out="empty")
    _label(tmp_path, calib, dets, out="empty")  # a pseudo-label folder: resumed


def test_an_index_that_does_not_describe_its_chunks_is_refused(tmp_path):
    import json
    calib, dets = _recording(tmp_path, frames=2)
    labels = _label(tmp_path, calib, dets)
    index = json.loads((labels / "index.json").read_text())
    index["chunks"][0]["last_frame"] = 7
    (labels / "index.json").write_text(json.dumps(index))
    with pytest.raises(DisposeInputError, match="last_frame 7, the chunk holds 1") as e:
        read_pseudo_labels(labels)
    assert e.value.field == "chunks.last_frame"


def test_dataset_labels_on_a_recording_and_an_unused_rig_warn(tmp_path):
    calib, dets = _recording(tmp_path, frames=1)
    labels = _label(tmp_path, calib, dets)
    import json
    index = json.loads((labels / "index.json").read_text())
    index["config"]["run"]["data"], index["config"]["run"]["dataset"] = "/data/shelf", "shelf"
    (labels / "index.json").write_text(json.dumps(index))
    rec = _rec(calib, dets, labels)
    with pytest.warns(UserWarning, match="label the shelf data /data/shelf"):
        stored_labels(rec, load_recording(rec))
    with pytest.warns(UserWarning, match="--rig CMU0 sets the rig of synthetic frames"):
        stage1_config(_args(tmp_path, rig="CMU0", calibration=str(calib), detections=str(dets)))


def test_an_interrupted_stage2_run_exports_its_weights(tmp_path, monkeypatch):
    from dispose.regression.model import load_stage2
    from dispose.training import stage2 as s2
    calib, dets = _recording(tmp_path, frames=2)
    cfg = stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib), detections=str(dets), steps=5,
                              config=_config_file(tmp_path, STAGE2_CFG, "c2.yaml")))
    calls = []
    real = s2.stage2_loss

    def loss_then_interrupt(model, batch, loss_cfg):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # as Ctrl-C inside the step
        return real(model, batch, loss_cfg)
    monkeypatch.setattr(s2, "stage2_loss", loss_then_interrupt)
    from dispose.training.loop import TrainingInterrupted
    with pytest.raises(TrainingInterrupted, match="weights are exported to .*model.safetensors"):
        s2.train_stage2(tmp_path / "run", cfg, progress=False)
    assert load_stage2(tmp_path / "run").cfg == cfg.model  # usable by predict at once


def test_pseudo_label_and_train_read_a_recording_as_predict_does(tmp_path, data_root, capsys):
    """--cameras, --min-score and --first-frame (BODY25 numbering) read the recording in pseudo-label
    and train as in predict; training on labels made with other reading flags is refused by name."""
    calib, dets = _recording(tmp_path, frames=3)
    names = [c["name"] for c in yaml.safe_load(calib.read_text())["cameras"]]
    labels = read_pseudo_labels(_label(tmp_path, calib, dets, "--cameras", ",".join(names[:3]), "--min-score", "0.2"))
    assert list(labels.camera_names) == names[:3]
    data = labels.config["run"]["data"]
    assert data["cameras"] == names[:3] and data["min_score"] == 0.2 and "first_frame" not in data  # given ones only
    with pytest.raises(DisposeInputError, match="other settings") as e:  # resumed with another reading: refused
        _label(tmp_path, calib, dets, "--cameras", ",".join(names[:3]), "--min-score", "0.3")
    assert e.value.field == "--min-score"
    with pytest.raises(DisposeInputError, match="other settings") as e:  # named, not the file list it changes
        _label(tmp_path, calib, dets, "--min-score", "0.2")
    assert e.value.field == "--cameras"
    rec = _rec(calib, dets, labels.path, cameras=tuple(names[:3]), min_score=0.2)
    frames = load_labelled_recording(rec)
    assert frames[0].cameras.names == tuple(names[:3]) and len(stored_labels(rec, frames)) == len(frames)
    for other, flag, now in ((replace(rec, min_score=0.0), "--min-score", "--min-score 0.0"),
                             (replace(rec, cameras=()), "--cameras", "all cameras")):  # not "[]"
        with pytest.raises(DisposeInputError, match=f"made with {flag}") as e:
            stored_labels(other, load_recording(replace(other, pseudo_labels="")))
        assert e.value.field.startswith("run.data.") and f"training reads the recording with {now}" in e.value.message
    args = _args(tmp_path, calibration=str(calib), detections=str(dets), cameras=",".join(names[:3]), min_score=0.2,
                 setup=None, first_frame=0)
    assert stage1_config(args).data.recording.cameras == tuple(names[:3])
    # BODY25 text files: --first-frame numbers their lines as in `dispose predict --first-frame`
    shelf = data_root / "shelf"
    numbered = read_pseudo_labels(_label(tmp_path, shelf / "calibration_shelf.json", shelf / "openpose_body25",
                                         "--image-size", "1032x776", "--first-frame", "300", "--frames", "300:302",
                                         out="shelf"))
    assert numbered.frame_index.tolist() == [300, 301]
    shelf_rec = RecordingConfig(str(shelf / "calibration_shelf.json"), str(shelf / "openpose_body25"),
                                pseudo_labels=str(numbered.path), image_size=(1032, 776), frames=(300, 302))
    with pytest.raises(DisposeInputError, match="made with --first-frame 300"):  # not "no frame has labels"
        load_labelled_recording(shelf_rec)
    assert [f.index for f in load_labelled_recording(replace(shelf_rec, first_frame=300))] == [300, 301]
    _label(tmp_path, calib, dets, "--frames", "0:10", out="ten")  # says how many of the range it has
    assert "--frames 0:10: 3 of its 10 frames have detections (0..2)" in capsys.readouterr().out
    with pytest.raises(DisposeInputError, match="--first-frame numbers the lines of BODY25") as e:
        _label(tmp_path, calib, dets, "--first-frame", "3", out="coco")
    assert e.value.field == "--first-frame"


def test_pseudo_label_warns_when_far_fewer_people_are_accepted_than_detected(tmp_path, monkeypatch):
    import dispose.pipeline.run as pipeline_run
    calib, dets = _recording(tmp_path, frames=3)
    with warnings.catch_warnings(record=True) as caught:  # a fitting recording: no such warning
        warnings.simplefilter("always")
        _label(tmp_path, calib, dets, out="fit")
    assert not [w for w in caught if "people found" in str(w.message)]
    monkeypatch.setattr(pipeline_run, "expected_people", lambda frames: 100)  # as if the detections showed 100 people
    with pytest.warns(UserWarning, match=r"only \d+ people found, although the detections suggest about 100"):
        _label(tmp_path, calib, dets, out="few")
