"""COCO keypoint result files: round trip, score filter, and malformed input."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dispose.data.coco import read_coco_detections, write_coco_detections
from dispose.data.skeletons import to_panoptic15
from dispose.errors import DisposeInputError

CAMS = ("00_03", "00_06")


def _poses(rng, n):
    p = np.zeros((n, 17, 3))
    p[..., 0] = rng.uniform(0, 1920, (n, 17))
    p[..., 1] = rng.uniform(0, 1080, (n, 17))
    p[..., 2] = rng.uniform(0.2, 1.0, (n, 17))
    return p


def test_round_trip(tmp_path, rng):
    data = {4: [_poses(rng, 2), _poses(rng, 0)], 7: [_poses(rng, 1), _poses(rng, 3)]}
    write_coco_detections(tmp_path, CAMS, data)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00_03.json", "00_06.json"]
    dets = read_coco_detections(tmp_path, CAMS)
    assert sorted(dets) == [4, 7]
    assert [v.num_detections for v in dets[4]] == [2, 0] and [v.num_detections for v in dets[7]] == [1, 3]
    np.testing.assert_allclose(dets[7][1].poses, to_panoptic15(data[7][1], "coco17"))
    assert dets[7][1].source_joint_set == "coco17"


def test_min_score_and_categories(tmp_path):
    kps = [10.0, 20.0, 0.9] * 17
    entries = [{"image_id": 0, "category_id": 1, "keypoints": kps, "score": 0.95},
               {"image_id": 0, "category_id": 1, "keypoints": kps, "score": 0.2},
               {"image_id": 1, "category_id": 2, "keypoints": kps, "score": 0.99}]
    (tmp_path / "0.json").write_text(json.dumps(entries))
    assert read_coco_detections(tmp_path, ["0"])[0][0].num_detections == 2
    dets = read_coco_detections(tmp_path, ["0"], min_score=0.5)
    assert list(dets) == [0] and dets[0][0].num_detections == 1  # category 2 skipped, low score dropped


@pytest.mark.parametrize("entry, match", [
    ({"image_id": 0, "keypoints": [1.0] * 50, "score": 1.0}, "51 numbers"),
    ({"image_id": 0.5, "keypoints": [1.0] * 51, "score": 1.0}, "image_id"),
    ({"image_id": "3", "keypoints": [1.0] * 51, "score": 1.0}, "image_id"),
    ({"image_id": 0, "keypoints": [float("nan")] * 51, "score": 1.0}, "NaN"),
    ({"keypoints": [1.0] * 51}, "image_id or keypoints"),
])
def test_malformed_entries(tmp_path, entry, match):
    (tmp_path / "0.json").write_text(json.dumps([entry]))
    with pytest.raises(DisposeInputError, match=match) as info:
        read_coco_detections(tmp_path, ["0"])
    assert "0.json" in str(info.value)


def test_missing_camera_file(tmp_path):
    (tmp_path / "0.json").write_text("[]")
    with pytest.raises(DisposeInputError, match="camera '1'.*'0'"):
        read_coco_detections(tmp_path, ["0", "1"])
    with pytest.raises(DisposeInputError, match="not found"):
        read_coco_detections(tmp_path / "missing", ["0"])
