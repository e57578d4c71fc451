"""End-to-end tests of the command line (small inputs; every command and its errors)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from coco_helpers import predict_from_coco_folder

from dispose.cli.main import build_parser, main
from dispose.configio import config_to_dict
from dispose.data.calibration import write_native_calibration
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.output import read_predictions


def test_every_command_has_help(capsys):
    parser = build_parser()
    for cmd in ("demo", "predict", "eval", "pseudo-label", "train", "bench"):
        with pytest.raises(SystemExit) as e:
            parser.parse_args([cmd, "--help"])
        assert e.value.code == 0
    assert "predict" in capsys.readouterr().out


def test_demo_writes_predictions_and_png(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "3", "--method", "mvpose"]) == 0
    out = capsys.readouterr().out
    assert "Recall@500" in out and "MPJPE" in out
    preds = read_predictions(tmp_path / "predictions.json")
    assert len(preds) == 3 and all(p.poses.shape[1:] == (15, 3) for p in preds)
    assert (tmp_path / "scene.png").stat().st_size > 10_000
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["pose"]["recall500"] > 0.9
    assert metrics["provenance"]["command"] == f"dispose demo --out {tmp_path} --frames 3 --method mvpose"
    assert "checkpoint" not in metrics  # a training-free method
    settings = json.loads((tmp_path / "predictions.json").read_text())["settings"]  # how the file was made
    assert settings["pipeline_config"] == metrics["pipeline_config"] and settings["scene_config"]["num_views"] == 5


def test_predict_on_coco_folder_recovers_synthetic_people(tmp_path):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=3), 2)
    assert predict_from_coco_folder(tmp_path, frames, "mvpose") == 0
    out = tmp_path / "poses.json"
    doc = json.loads(out.read_text())
    assert doc["units"] == "mm" and doc["joint_names"][2] == "mid_hip"
    # the settings of the run and the pipeline's whole config are recorded with the result
    assert doc["settings"]["pipeline_config"] == config_to_dict(PipelineConfig())
    assert doc["settings"]["precision"] == "float32" and doc["settings"]["detection_files"]
    preds = read_predictions(out)
    assert all(p.track is not None and len(p.track) == p.poses.shape[0] for p in preds)
    for f, p in zip(frames, preds):
        assert p.frame == f.index
        assert p.poses.shape[0] == 2
        # every GT root has a predicted root within 100 mm
        d = np.linalg.norm(p.poses[:, None, 2] - f.gt.poses[None, :, 2], axis=-1)
        assert (d.min(0) < 100).all()


def test_predict_reports_bad_calibration(tmp_path, capsys):
    bad = tmp_path / "calib.json"
    bad.write_text(json.dumps({"cameras": [{"name": "a"}]}))
    (tmp_path / "dets").mkdir()
    code = main(["predict", "--calibration", str(bad), "--detections", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    assert code == 2 and "calib.json" in err


def test_predict_reports_missing_detection_files(tmp_path, capsys):
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=0), 1)
    write_native_calibration(frames[0].cameras, tmp_path / "calib.json")
    (tmp_path / "dets").mkdir()
    code = main(["predict", "--calibration", str(tmp_path / "calib.json"), "--detections", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    assert code == 2 and "dets" in err and "--detections" in err


def test_eval_shelf_few_frames(data_root, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["eval", "shelf", "--data", str(data_root / "shelf"), "--method", "mvpose", "--frames", "300:306",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Act 1" in text and "voxelpose" in text and "dispose_release" in text
    doc = json.loads(out.read_text())
    assert doc["frames"] == 6 and 0.5 < doc["pcp_voxelpose"]["average"] <= 1.0
    assert "identity switches" in text
    assert doc["frame_indices"] == "300..305" and doc["data"] == str((data_root / "shelf").resolve())
    assert doc["provenance"]["command"].startswith("dispose eval shelf --data")
    ids = doc["identities"]  # two actors in frames 300..305, each one track
    assert (ids["people"], ids["person_frames"], ids["matched"], ids["id_switches"]) == (2, 12, 12, 0)


def test_eval_panoptic_requires_simulation_flag(data_root, capsys):
    code = main(["eval", "panoptic", "--data", str(data_root / "panoptic"), "--method", "mvpose"])
    assert code == 2 and "--simulate-detections" in capsys.readouterr().err


def test_eval_panoptic_simulated(data_root, capsys):
    assert main(["eval", "panoptic", "--data", str(data_root / "panoptic" / "160906_band1"), "--method", "mvpose",
                 "--simulate-detections", "1", "--frames", "168:171"]) == 0
    assert "simulated" in capsys.readouterr().out


def test_pseudo_label_resumes(tmp_path, capsys):
    out = tmp_path / "pl"
    assert main(["pseudo-label", "--data", "synthetic", "--solver", "mvpose", "--frames", "0:4", "--out", str(out)]) == 0
    assert main(["pseudo-label", "--data", "synthetic", "--solver", "mvpose", "--frames", "0:6", "--out", str(out)]) == 0
    assert "4 already done" in capsys.readouterr().out


def test_bad_frame_range_is_reported(capsys):
    assert main(["eval", "synthetic", "--frames", "abc"]) == 2
    assert "START:STOP" in capsys.readouterr().err


def test_eval_with_workers_equals_one_process(data_root, tmp_path):
    """`--workers 2` splits the frames between worker processes and gives the same figures."""
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    args = ["eval", "shelf", "--data", str(data_root / "shelf"), "--method", "mvpose", "--frames", "300:308"]
    assert main(args + ["--json", str(one)]) == 0
    assert main(args + ["--json", str(two), "--workers", "2", "--batch-frames", "3"]) == 0
    a, b = json.loads(one.read_text()), json.loads(two.read_text())
    assert a["pcp_voxelpose"] == b["pcp_voxelpose"] and a["frames"] == b["frames"] == 8


def test_bad_worker_count_is_a_clear_error(capsys):
    assert main(["eval", "synthetic", "--frames", "0:2", "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err


def test_help_does_not_import_torch():
    """`dispose --help` stays instant: the parser module imports no torch (choices are literal copies)."""
    import subprocess
    import sys
    code = "import sys, dispose.cli.main as m; m.build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_predict_warns_plainly_when_translations_are_not_mm(tmp_path, capsys):
    """A calibration in metres: a one-line warning about units, and one that no person was found."""
    from dispose.data.coco import write_coco_detections
    from coco_helpers import p15_to_coco
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=3), 2)
    cams = frames[0].cameras
    write_native_calibration(cams, tmp_path / "calib.json")
    doc = json.loads((tmp_path / "calib.json").read_text())
    for c in doc["cameras"]:
        c["t"] = [x / 1000 for x in c["t"]]
    (tmp_path / "calib.json").write_text(json.dumps(doc))
    write_coco_detections(tmp_path / "dets", cams.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in frames})
    assert main(["predict", "--calibration", str(tmp_path / "calib.json"), "--detections", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "poses.json"), "--method", "triangulate"]) == 0
    err = capsys.readouterr().err
    assert "dispose predict: warning: " in err and "are the translations in metres" in err
    assert "no person found" in err
    assert "UserWarning" not in err and "return " not in err  # no Python warning format, no source line


def _coco_rig(tmp_path, views=4, index_names=False):
    """A synthetic rig written as a user would: native calibration + one COCO file per camera."""
    from coco_helpers import p15_to_coco
    from dispose.data.coco import write_coco_detections
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=views, seed=3), 2)
    cams = frames[0].cameras
    write_native_calibration(cams, tmp_path / "calib.json")
    names = [str(v) for v in range(views)] if index_names else cams.names
    write_coco_detections(tmp_path / "dets", names, {f.index: [p15_to_coco(v.poses) for v in f.views] for f in frames})
    return frames, cams


def _predict(tmp_path, *extra):
    return main(["predict", "--calibration", str(tmp_path / "calib.json"), "--detections", str(tmp_path / "dets"),
                 "--method", "triangulate", *extra])


@pytest.mark.parametrize("index_names", [False, True])
def test_predict_camera_subset_reads_each_cameras_own_file(tmp_path, index_names):
    """--cameras with files named by camera or by rig index: the subset's detections are its own."""
    frames, cams = _coco_rig(tmp_path, index_names=index_names)
    subset = ",".join(cams.names[1:])
    assert _predict(tmp_path, "--cameras", subset, "--out", str(tmp_path / "p.json")) == 0
    for f, p in zip(frames, read_predictions(tmp_path / "p.json")):
        d = np.linalg.norm(p.poses[:, None, 2] - f.gt.poses[None, :, 2], axis=-1)
        assert p.poses.shape[0] >= 1 and (d.min(1) < 50).all()  # other cameras' files would give no such fit


def test_predict_refuses_bad_flags_and_outputs(tmp_path, capsys):
    _coco_rig(tmp_path)
    out = str(tmp_path / "p.json")
    cases = [(("--cameras", "0,0", "--out", out), "--cameras"),
             (("--cameras", "a,,b", "--out", out), "camera name 2 of 3 is empty"),
             (("--out", str(tmp_path / "calib.json")), "would overwrite the input"),
             (("--out", str(tmp_path / "dets" / "x.json")), "would overwrite the input"),
             (("--out", str(tmp_path)), "is a folder"),
             (("--min-score", "2", "--out", out), "--min-score"),
             (("--first-frame", "-3", "--out", out), "--first-frame"),
             (("--image-size", "640x480", "--out", out), "does not apply to a native calibration"),
             (("--workers", "0", "--out", out), "--workers")]
    for extra, message in cases:
        if extra[:2] == ("--cameras", "0,0"):
            extra = ("--cameras", f"{read_cam_names(tmp_path)[0]},{read_cam_names(tmp_path)[0]}", *extra[2:])
        if extra[:2] == ("--cameras", "a,,b"):  # an empty name between two commas: refused, not dropped
            extra = ("--cameras", f"{read_cam_names(tmp_path)[0]},,{read_cam_names(tmp_path)[1]}", *extra[2:])
        assert _predict(tmp_path, *extra) == 2, extra
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (extra, err)
    assert not (tmp_path / "p.json").exists()
    assert json.loads((tmp_path / "calib.json").read_text())["format"] == "dispose.cameras"  # untouched


def read_cam_names(tmp_path):
    return [c["name"] for c in json.loads((tmp_path / "calib.json").read_text())["cameras"]]


def test_body25_without_image_size_is_an_error(tmp_path, data_root, capsys):
    shelf = data_root / "shelf"
    code = main(["predict", "--calibration", str(shelf / "calibration_shelf.json"), "--detections",
                 str(shelf / "openpose_body25"), "--out", str(tmp_path / "p.json"), "--method", "triangulate"])
    err = capsys.readouterr().err
    assert code == 2 and "--image-size" in err and "BODY25" in err
    assert "principal point" not in err  # no size-estimate warning before the refusal of that same cause
    # COCO files run with the estimated sizes, and the reader's warning says so
    from dispose.data.coco import write_coco_detections
    write_coco_detections(tmp_path / "coco", [str(v) for v in range(5)],
                          {0: [np.tile([[500.0, 400.0, 0.9]], (1, 17, 1))] * 5})
    code = main(["predict", "--calibration", str(shelf / "calibration_shelf.json"), "--detections",
                 str(tmp_path / "coco"), "--out", str(tmp_path / "q.json"), "--method", "triangulate"])
    assert code == 0 and "twice" in capsys.readouterr().err


def test_commands_check_their_numbers_and_paths_first(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    cases = [(["demo", "--out", str(tmp_path / "d"), "--frames", "0"], "--frames"),
             (["demo", "--out", str(tmp_path / "d"), "--views", "1"], "--views"),
             (["demo", "--out", str(tmp_path / "file")], "is not a folder"),
             (["eval", "synthetic", "--frames", "5:0", "--method", "triangulate"], "--frames"),
             (["eval", "synthetic", "--frames", "0:2", "--method", "triangulate", "--json", str(tmp_path)],
              "is a folder"),
             (["eval", "shelf", "--setup", "CMU1", "--method", "triangulate"], "--setup"),
             (["eval", "shelf", "--setup", "CMU0", "--method", "triangulate"], "--setup"),
             (["eval", "synthetic", "--setup", "CMU3", "--method", "triangulate"], "--setup"),
             (["eval", "synthetic", "--head", "both", "--method", "triangulate"], "--head"),
             (["eval", "panoptic", "--simulate-detections", "-1"], "--simulate-detections")]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)


def test_eval_synthetic_frames_keep_their_indices(tmp_path):
    from dispose.cli.datasets import load_dataset_frames
    frames, _ = load_dataset_frames("synthetic", None, range(7, 9), None)
    assert [f.index for f in frames] == [7, 8]
    ref = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=0), 9)
    assert np.array_equal(frames[1].gt.poses, ref[8].gt.poses)


def test_os_errors_are_one_line(tmp_path, capsys, monkeypatch):
    import dispose.cli.demo as demo

    def fail(args):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x"))
    monkeypatch.setattr(demo, "run", fail)
    assert main(["demo", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dispose demo: error: ") and "Permission denied" in err and str(tmp_path / "x") in err


def test_dispose_warnings_print_once_per_command(capsys):
    import warnings

    from dispose.cli.main import _plain_warnings
    from dispose.data import user_detections  # a module inside the package: its warnings are dispose's
    with _plain_warnings("predict"):
        for _ in range(3):
            warnings.warn_explicit("the same check", UserWarning, user_detections.__file__, 1)
        warnings.warn_explicit("another check", UserWarning, user_detections.__file__, 2)
    err = capsys.readouterr().err
    assert err.count("dispose predict: warning: the same check") == 1 and "another check" in err


def test_predict_figures(tmp_path, capsys):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=4), 5)
    figs = tmp_path / "figs"
    assert predict_from_coco_folder(tmp_path, frames, "mvpose", ("--figures", str(figs), "--max-figures", "2")) == 0
    pngs = sorted(figs.glob("*.png"))
    assert [p.name for p in pngs] == ["frame_000000.png", "frame_000004.png"]  # first and last
    assert all(p.stat().st_size > 10_000 for p in pngs)
    assert "wrote 2 figures" in capsys.readouterr().out
    (tmp_path / "file").write_text("x")
    assert predict_from_coco_folder(tmp_path, frames[:1], "mvpose", ("--figures", str(tmp_path / "file"))) == 2
    assert "--figures" in capsys.readouterr().err
    assert predict_from_coco_folder(tmp_path, frames[:1], "mvpose", ("--figures", str(figs), "--max-figures", "0")) == 2
    assert predict_from_coco_folder(tmp_path, frames[:1], "mvpose", ("--max-figures", "3")) == 2  # needs --figures
    assert "--max-figures needs --figures" in capsys.readouterr().err
    assert predict_from_coco_folder(tmp_path, frames[:1], "mvpose", ("--figures", str(tmp_path / "dets"))) == 2
    assert "would write into the input" in capsys.readouterr().err


def test_predict_frames_range(tmp_path, capsys):
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=2), 4)
    assert predict_from_coco_folder(tmp_path, frames, "mvpose", ("--frames", "1:3")) == 0
    assert [p.frame for p in read_predictions(tmp_path / "poses.json")] == [1, 2]
    assert predict_from_coco_folder(tmp_path, frames, "mvpose", ("--frames", "10:20")) == 2
    err = capsys.readouterr().err
    assert "--frames" in err and "no frame with detections" in err and "the files hold frames 0..3" in err
    assert predict_from_coco_folder(tmp_path, frames, "mvpose", ("--frames", "2:9")) == 0
    assert "--frames 2:9: 2 of its 7 frames have detections (2..3)" in capsys.readouterr().out


def test_predict_warns_when_many_detections_have_no_root(tmp_path, capsys):
    from dataclasses import replace as dc_replace

    from dispose.data.skeletons import PANOPTIC15
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=6), 2)
    hidden = []
    for f in frames:
        views = []
        for v in f.views:
            p = np.asarray(v.poses).copy()
            for j in (PANOPTIC15.root, PANOPTIC15.index("l_hip"), PANOPTIC15.index("r_hip")):
                p[:, j] = 0.0
            views.append(dc_replace(v, poses=p))
        hidden.append(dc_replace(f, views=tuple(views)))
    assert predict_from_coco_folder(tmp_path, hidden, "compose") == 0
    err = capsys.readouterr().err
    assert "have no mid-hip, no hip" in err and "--method mvpose" in err
    assert predict_from_coco_folder(tmp_path, hidden, "mvpose") == 0
    assert "no mid-hip, no hip" not in capsys.readouterr().err
    assert predict_from_coco_folder(tmp_path, frames, "compose") == 0  # intact files: no warning
    assert "no mid-hip, no hip" not in capsys.readouterr().err


def test_the_python_api_example_of_the_docs_runs(tmp_path, monkeypatch):
    import runpy
    from pathlib import Path
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(Path(__file__).resolve().parents[1] / "docs" / "scripts" / "api_example.py"))
    assert (tmp_path / "predictions.json").is_file()


def test_in_memory_frames_get_the_readers_range_warnings_and_an_empty_run_warns():
    from dataclasses import replace as dc_replace
    from dispose.data.frames import Frame, ViewDetections
    from dispose.pipeline.methods import make_method
    from dispose.pipeline.run import run_method
    scene = generate_frames(SceneConfig(num_people=(2, 2), num_views=3, seed=3), 2)
    size = scene[0].cameras.image_size.numpy()

    def built(f, scale):
        views = tuple(ViewDetections(poses=v.poses * np.array([scale / size[i][0], scale / size[i][1], 1.0]))
                      for i, v in enumerate(f.views))
        return Frame(index=f.index, cameras=f.cameras, views=views)  # meta empty: built in Python
    negative = [Frame(index=f.index, cameras=f.cameras,
                      views=tuple(ViewDetections(poses=v.poses * np.array([1.0, 1.0, -1.0])) for v in f.views))
                for f in scene]
    with pytest.warns(UserWarning, match="scores are negative; dispose reads a score <= 0 as a missing joint"):
        run_method(make_method("triangulate"), negative, progress=False)
    normalised = [built(f, 1.0) for f in scene]
    with pytest.warns(UserWarning, match="in-memory detections: camera .*normalised coordinates"):
        with pytest.warns(UserWarning, match="no person found, although 2 frames have detections"):
            preds, _ = run_method(make_method("triangulate"), normalised, progress=False)
    assert all(p.poses.shape[0] == 0 for p in preds)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_method(make_method("triangulate"), [dc_replace(f, meta={}) for f in scene], progress=False)


def test_a_frame_refuses_a_view_count_mismatch():
    from dispose.data.frames import Frame
    from dispose.errors import DisposeInputError
    f = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=3), 1)[0]
    with pytest.raises(DisposeInputError, match="Frame.views.*3 views for 4 cameras"):
        Frame(index=0, cameras=f.cameras, views=f.views[:3])


def test_an_interrupt_wrapped_by_an_import_is_a_plain_interrupt():
    from dispose.cli.main import _caused_by_interrupt
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as k:
            raise RuntimeError("Error calling __set_name__") from k
    except RuntimeError as e:
        assert _caused_by_interrupt(e)
    assert not _caused_by_interrupt(RuntimeError("other"))


def test_an_unknown_flag_shows_its_commands_usage(capsys):
    with pytest.raises(SystemExit) as e:
        main(["predict", "--calibration", "c.json", "--detections", "d", "--out", "o.json", "--bogus"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("usage: dispose predict") and "unrecognized arguments: --bogus" in err
    with pytest.raises(SystemExit):
        main(["--bogus"])
    assert capsys.readouterr().err.startswith("usage: dispose [-h]")


def test_a_wrong_checkpoint_is_refused_before_the_data_is_read(tmp_path, capsys):
    """Checkpoint errors come first (the detections folder here does not even exist), for each flag."""
    calib = tmp_path / "calib.json"
    calib.write_text("{}")
    base = ["predict", "--calibration", str(calib), "--detections", str(tmp_path / "none"), "--out",
            str(tmp_path / "p.json")]
    cases = [(["--checkpoint", str(calib)], "field '--checkpoint': not a checkpoint's weights"),
             (["--stage2-checkpoint", str(tmp_path / "missing")], "field '--stage2-checkpoint': no such file"),
             (["--stage2-checkpoint", str(tmp_path)], "field '--stage2-checkpoint': no Stage II weights"),
             (["--method", "mvpose+stage2", "--checkpoint", str(calib)], "field '--checkpoint': not a checkpoint's"),
             (["--method", "mvpose", "--checkpoint", str(calib)], "training-free and takes no checkpoint")]
    for extra, message in cases:
        assert main(base + extra) == 2
        assert message in capsys.readouterr().err, extra
    assert main(["eval", "shelf", "--data", str(tmp_path / "none"), "--checkpoint", str(calib)]) == 2
    assert "not a checkpoint's weights" in capsys.readouterr().err


def test_results_name_the_checkpoints_the_method_used(tmp_path):
    from dispose.cli.common import method_checkpoints
    ckpt = tmp_path / "s1"
    ckpt.mkdir()
    (ckpt / "stage1.safetensors").write_bytes(b"x")
    named = method_checkpoints("dispose", str(ckpt), None)
    assert named["stage2_checkpoint"] == "shipped" and named["checkpoint"]["path"] == str(ckpt.resolve())
    assert named["checkpoint"]["files"][0][:2] == ["stage1.safetensors", 1]  # name, size (and mtime)
    assert method_checkpoints("dispose-stage1", "shipped", None) == {"checkpoint": "shipped"}
    assert method_checkpoints("mvpose+stage2", None, None) == {"stage2_checkpoint": "shipped"}
    assert method_checkpoints("compose", None, None) == {}


def test_eval_says_when_its_zeros_mean_no_detections_or_mismatched_data(data_root, capsys):
    samples = data_root / "voxelpose_format_samples"
    assert main(["eval", "campus", "--data", str(samples / "campus"), "--frames", "0:3", "--method", "mvpose"]) == 0
    assert "has any 2D detection: every score above is 0 for that reason" in capsys.readouterr().err
    # this cut's detections do not belong to its ground truth: people are found, no limb is right
    assert main(["eval", "shelf", "--data", str(samples / "shelf"), "--frames", "0:3", "--method", "mvpose"]) == 0
    assert "but none fits the ground truth" in capsys.readouterr().err
    assert main(["eval", "shelf", "--data", str(data_root / "shelf"), "--frames", "300:302", "--method", "mvpose"]) == 0
    assert "warning" not in capsys.readouterr().err
