"""``dispose predict`` from files as a user writes them, on real Panoptic geometry: the Panoptic calibration
JSON (cm, y-down world, lens distortion) and one COCO results file per camera. The 3D poses must match the
ground truth in the z-up millimetre world that the dataset loader uses."""
from __future__ import annotations

import numpy as np

from coco_helpers import p15_to_coco

from dispose.cli.datasets import load_dataset_frames
from dispose.cli.main import main
from dispose.data.coco import write_coco_detections
from dispose.pipeline.output import read_predictions


def test_predict_on_panoptic_calibration_and_coco_files_matches_ground_truth(data_root, tmp_path):
    sequence = data_root / "panoptic" / "160906_band1"
    frames, _ = load_dataset_frames("panoptic", str(sequence), None, 0)  # detections through the true distortion
    frames = frames[:5]
    cams = frames[0].cameras
    assert np.abs(cams.dist.numpy()).max() > 0.1  # a real lens distortion to undo
    write_coco_detections(tmp_path / "dets", cams.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in frames})
    calibration = next(sequence.glob("calibration_*.json"))
    out = tmp_path / "poses.json"
    assert main(["predict", "--calibration", str(calibration), "--setup", "CMU0", "--detections",
                 str(tmp_path / "dets"), "--out", str(out), "--method", "mvpose"]) == 0
    preds = read_predictions(out)
    assert [p.frame for p in preds] == [f.index for f in frames]
    errors = []
    for frame, pred in zip(frames, preds):
        assert len(pred.poses) == frame.gt.num_people
        d = np.linalg.norm(pred.poses[:, None] - frame.gt.poses[None], axis=-1)  # (P, G, J) mm
        for p, g in enumerate(d.mean(-1).argmin(1)):
            errors.append(d[p, g][pred.valid[p] & frame.gt.visible[g]])
    assert np.concatenate(errors).mean() < 25.0  # 14 mm measured (distortion left out: 35 mm, docs/results.md)


def test_panoptic_eval_frames_are_the_test_split_when_its_sequences_are_there(data_root, tmp_path, capsys):
    """evaluation_and_peers.md §1a: the four test sequences, every 12th ground-truth file; a folder without them
    is evaluated whole, with a note that it is not the test split."""
    from dispose.data.panoptic import TEST_STRIDE
    root = tmp_path / "panoptic"
    root.mkdir()
    (root / "160906_band4").symlink_to(data_root / "panoptic" / "160906_band1")  # a test sequence's name
    (root / "160906_band2").symlink_to(data_root / "panoptic" / "160906_band2")  # a training sequence
    frames, info = load_dataset_frames("panoptic", str(root), None, 0)
    gt_files = sorted((data_root / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19").glob("*.json"))
    expected = [int(f.stem.split("_")[1]) for f in gt_files][::TEST_STRIDE]
    assert [f.index for f in frames] == expected and len(expected) == 2
    assert info["sequences"] == ["160906_band4"] and info["split"].startswith("the test split")
    assert "frames: the test split" in capsys.readouterr().out
    frames, info = load_dataset_frames("panoptic", str(data_root / "panoptic"), None, 0)
    assert len(frames) == 41 and "NOT the test split" in info["split"]
    assert "NOT the test split" in capsys.readouterr().out


def test_pseudo_labels_of_panoptic_keep_every_frame(data_root, tmp_path, monkeypatch):
    """pseudo-label reads every frame with ground truth of the sequences given (labels for training), not eval's
    test split, also when the folder holds a test sequence."""
    import dispose.cli.pseudo_label as pseudo_label
    from dispose.errors import DisposeInputError
    root = tmp_path / "panoptic"
    root.mkdir()
    (root / "160906_band4").symlink_to(data_root / "panoptic" / "160906_band1")  # a test sequence's name
    (root / "160906_band2").symlink_to(data_root / "panoptic" / "160906_band2")
    seen = {}

    def loaded(dataset, data, frames, seed, setup=None, split="test"):
        seen.update(dataset=dataset, split=split)
        got = load_dataset_frames(dataset, data, frames, seed, setup, split)
        seen["frames"] = len(got[0])
        raise DisposeInputError("stop here")
    monkeypatch.setattr(pseudo_label, "load_dataset_frames", loaded)
    assert main(["pseudo-label", "--data", str(root), "--simulate-detections", "0", "--out", str(tmp_path / "l")]) == 2
    assert seen == {"dataset": "panoptic", "split": "all", "frames": 40}
