"""Real-data checks of the evaluation protocol (Shelf actorsGT.mat, Panoptic GT JSON)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dispose.evaluation.pcp import PcpEvaluator
from dispose.evaluation.pose_metrics import PoseEvaluator
from dispose.evaluation.root_metrics import RootEvaluator, gt_roots_from_poses

SHELF_TEST_FRAMES = range(300, 601)  # inclusive 300..600 (VoxelPose / release)
PANOPTIC_VISIBLE = 0.1  # joints19 confidence > 0.1 is visible
PANOPTIC_ROOT = 2


def _shelf_gt(data_root):
    scipy_io = pytest.importorskip("scipy.io")
    actors = scipy_io.loadmat(data_root / "shelf" / "actorsGT.mat")["actor3D"][0]
    for f in SHELF_TEST_FRAMES:
        ids = [a for a in range(len(actors)) if actors[a][f, 0].size]
        yield np.stack([actors[a][f, 0] * 1000.0 for a in ids]) if ids else np.zeros((0, 14, 3)), np.array(ids)


def test_shelf_gt_against_itself(data_root):
    exact, noisy = PcpEvaluator(dataset="shelf"), PcpEvaluator(dataset="shelf")
    rng = np.random.default_rng(0)
    for gt, ids in _shelf_gt(data_root):
        exact.add_frame(gt, gt, ids)
        noisy.add_frame(gt + rng.normal(0, 60.0, gt.shape), gt, ids)
    r = exact.result()
    assert r.num_instances == {0: 279, 1: 37, 2: 161, 3: 33}  # counts listed in shared/data/README.md
    assert r.average == 1.0 and r.recall500 == 1.0 and r.recall500_all_actors == 1.0
    n = noisy.result()
    assert 0.3 < n.average < 1.0
    assert n.bone_group_pcp["Torso"] > n.bone_group_pcp["Lower arms"]  # short parts suffer most


def _panoptic_frames(data_root):
    folder = data_root / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19"
    for path in sorted(folder.glob("body3DScene_*.json")):
        bodies = json.loads(path.read_text())["bodies"]
        joints = [np.asarray(b["joints19"], dtype=np.float64).reshape(-1, 4)[:15] for b in bodies]
        joints = [j for j in joints if j[PANOPTIC_ROOT, 3] > PANOPTIC_VISIBLE]  # person dropped if root invisible
        if not joints:
            continue
        j = np.stack(joints)
        yield j[..., :3] * 10.0, j[..., 3] > PANOPTIC_VISIBLE  # cm -> mm


def test_panoptic_gt_pose_and_root_metrics(data_root):
    rng = np.random.default_rng(1)
    perfect, noisy, roots = PoseEvaluator(), PoseEvaluator(), RootEvaluator()
    num_persons = 0
    for gt, vis in _panoptic_frames(data_root):
        num_persons += len(gt)
        scores = rng.uniform(0.1, 1.0, len(gt))
        perfect.add_frame(gt, scores, gt, vis)
        noisy.add_frame(gt + rng.normal(0, 20.0, gt.shape), scores, gt, vis)
        r, valid = gt_roots_from_poses(gt, vis)
        roots.add_frame(r + [0, 0, 30.0], scores, r, valid)
    assert num_persons > 0
    p = perfect.result()
    assert p.num_gt == num_persons and p.mpjpe == 0.0 and p.recall500 == 1.0
    assert p.ap[25] == pytest.approx(1.0, abs=1e-4)
    n = noisy.result()
    assert 25 < n.mpjpe < 40  # E|N(0, 20 I3)| ~ 31.9 mm
    assert n.ap[25] < 0.5 < n.ap[50]
    rr = roots.result()
    assert rr.mde == pytest.approx(30.0) and rr.ap[25] == 0.0 and rr.ap[50] == pytest.approx(1.0, abs=1e-4)


def _shelf_copy(tmp_path, data_root, gt=True, body25=range(5)):
    """A Shelf folder of links to the real files (some left out)."""
    shelf, out = data_root / "shelf", tmp_path / "shelf"
    (out / "openpose_body25").mkdir(parents=True)
    (out / "calibration_shelf.json").symlink_to(shelf / "calibration_shelf.json")
    if gt:
        (out / "actorsGT.mat").symlink_to(shelf / "actorsGT.mat")
    for v in body25:
        (out / "openpose_body25" / f"{v}.txt").symlink_to(shelf / "openpose_body25" / f"{v}.txt")
    return out


def test_eval_of_a_shelf_copy_missing_files_names_them(tmp_path, data_root, capsys):
    """A fresh-user audit: without actorsGT.mat eval exited 0 with tables of '--'; without one BODY25 file it
    said "no 2D detections found" without naming the file."""
    from dispose.cli.main import main
    no_gt = _shelf_copy(tmp_path / "a", data_root, gt=False)
    assert main(["eval", "shelf", "--data", str(no_gt), "--method", "triangulate", "--frames", "300:302"]) == 2
    err = capsys.readouterr().err
    assert "no ground truth" in err and "actorsGT.mat" in err
    one_missing = _shelf_copy(tmp_path / "b", data_root, body25=(0, 1, 2, 4))
    assert main(["eval", "shelf", "--data", str(one_missing), "--method", "triangulate", "--frames", "300:302"]) == 2
    assert "['3.txt'] are missing" in capsys.readouterr().err
    whole = _shelf_copy(tmp_path / "c", data_root)
    assert main(["eval", "shelf", "--data", str(whole), "--method", "triangulate", "--frames", "300:302"]) == 0
