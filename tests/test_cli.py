"""End-to-end tests of the command line (small inputs; every command and its errors)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from coco_helpers import predict_from_coco_folder

from dispose.cli.main import build_parser, main
from dispose.data.calibration import write_native_calibration
from dispose.data.synthetic import SceneConfig, generate_frames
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


def test_predict_on_coco_folder_recovers_synthetic_people(tmp_path):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=3), 2)
    assert predict_from_coco_folder(tmp_path, frames, "mvpose") == 0
    out = tmp_path / "poses.json"
    doc = json.loads(out.read_text())
    assert doc["units"] == "mm" and doc["joint_names"][2] == "mid_hip"
    preds = read_predictions(out)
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
