"""CMU Panoptic: body3DScene ground truth (cm -> mm, z up) and sequence loading with cameras and images."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dispose.data.calibration import PANOPTIC_SETUPS
from dispose.data.panoptic import PanopticSequence, load_panoptic, read_body3d_scene
from dispose.errors import DisposeInputError

ULTIMATUM_CAMS = ("00_00", "00_01", "00_03", "00_07", "00_16")


def _inside_rate(frames) -> float:
    seen = total = 0
    for fr in frames:
        uv, depth = fr.cameras.project(torch.as_tensor(fr.gt.poses))  # (V, P, 15, 2)
        ok = fr.cameras.inside_image(uv) & (depth > 0)
        vis = torch.as_tensor(fr.gt.visible)[None].expand_as(ok)
        seen += int((ok & vis).sum())
        total += int(vis.sum())
    return seen / total


@pytest.mark.parametrize("seq", ["160906_band1", "160906_band2"])
def test_band_sequences(data_root, seq):
    frames = load_panoptic(data_root / "panoptic" / seq, setup="CMU0")
    assert len(frames) == 20
    assert frames[0].cameras.names == PANOPTIC_SETUPS["CMU0"]
    assert [f.index for f in frames] == sorted(f.index for f in frames)
    for fr in frames:
        assert fr.gt.joint_set == "panoptic15" and fr.gt.poses.shape[1:] == (15, 3)
        assert fr.gt.visible[:, 2].all()  # people without a visible root are dropped
        assert fr.num_views == 5 and all(v.num_detections == 0 for v in fr.views)
        assert fr.image_paths == (None,) * 5
    assert _inside_rate(frames) > 0.9  # measured 0.95
    # z up, mm: hips 0.3-1.2 m above the floor (the band members sit), noses above hips above ankles
    gt = frames[0].gt
    assert 300 < np.median(gt.poses[:, 2, 2]) < 1200
    assert (gt.poses[:, 1, 2] > gt.poses[:, 2, 2]).all()
    assert np.median(gt.poses[:, [8, 14], 2]) < 200


def test_ultimatum_frame_with_images(data_root):
    seq = PanopticSequence.open(data_root / "panoptic" / "160422_ultimatum1", cameras=ULTIMATUM_CAMS)
    assert seq.frame_indices == (10600,) and len(seq) == 1
    fr = seq.frame(10600)
    assert fr.gt.num_people == 6 and len(set(fr.gt.ids.tolist())) == 6
    assert all(p is not None and p.is_file() for p in fr.image_paths)
    assert fr.image_paths[2].name == "00_03_00010600.jpg"
    assert fr.cameras.image_size.tolist() == [[1920.0, 1080.0]] * 5
    assert _inside_rate([fr]) > 0.6  # measured 0.74: people at the dome's edge leave some views


def test_units_and_axes_against_raw_file(data_root):
    path = data_root / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19" / "body3DScene_00000169.json"
    gt = read_body3d_scene(path)
    raw = read_body3d_scene(path, z_up=False)
    np.testing.assert_allclose(gt.poses[..., 0], raw.poses[..., 0])
    np.testing.assert_allclose(gt.poses[..., 1], raw.poses[..., 2])
    np.testing.assert_allclose(gt.poses[..., 2], -raw.poses[..., 1])
    body = json.loads(path.read_text())["bodies"][0]
    j19 = np.asarray(body["joints19"]).reshape(19, 4)
    np.testing.assert_allclose(raw.poses[0], j19[:15, :3] * 10)
    np.testing.assert_array_equal(gt.visible[0], j19[:15, 3] > 0.1)
    assert gt.ids[0] == body["id"]


def test_invisible_root_and_errors(tmp_path, data_root):
    doc = {"bodies": [
        {"id": 3, "joints19": [1.0, -90.0, 2.0, 0.9] * 19},
        {"id": 4, "joints19": ([0.0, 0.0, 0.0, 0.9] * 2 + [0.0, 0.0, 0.0, 0.05] + [0.0, 0.0, 0.0, 0.9] * 16)},
    ]}
    path = tmp_path / "body3DScene_00000001.json"
    path.write_text(json.dumps(doc))
    gt = read_body3d_scene(path)
    assert gt.ids.tolist() == [3]
    np.testing.assert_allclose(gt.poses[0, 0], [10.0, 20.0, 900.0])
    path.write_text(json.dumps({"bodies": [{"id": 1, "joints19": [0.0] * 70}]}))
    with pytest.raises(DisposeInputError, match="joints19"):
        read_body3d_scene(path)
    path.write_text(json.dumps({"bodies": []}))
    assert read_body3d_scene(path).poses.shape == (0, 15, 3)
    band = data_root / "panoptic" / "160906_band1"
    with pytest.raises(DisposeInputError, match="frame 5 has no ground truth"):
        load_panoptic(band, frames=[5])
    with pytest.raises(DisposeInputError, match="CMU8"):
        load_panoptic(band, setup="CMU8")
    with pytest.raises(DisposeInputError, match="not found"):
        load_panoptic(tmp_path / "nope")


@pytest.mark.parametrize("edit,match", [
    ({"joints19": ["12.5x"] * 76}, "NaN, inf or text"),
    ({"id": "a"}, "not an integer"),
    ({"id": None}, "not an integer"),
])
def test_bad_body_entries_name_the_body(tmp_path, data_root, edit, match):
    src = sorted((data_root / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19").glob("*.json"))[0]
    doc = json.loads(src.read_text())
    doc["bodies"][0] = {**doc["bodies"][0], **edit}
    (tmp_path / "b.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match=match) as e:
        read_body3d_scene(tmp_path / "b.json")
    assert e.value.field.startswith("bodies[0]")


def test_one_id_given_to_two_bodies_is_refused(tmp_path, data_root):
    src = sorted((data_root / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19").glob("*.json"))[0]
    doc = json.loads(src.read_text())
    assert len(doc["bodies"]) >= 2
    doc["bodies"][1]["id"] = doc["bodies"][0]["id"]
    (tmp_path / "b.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="two bodies") as e:
        read_body3d_scene(tmp_path / "b.json")
    assert e.value.field == "bodies[1].id"
