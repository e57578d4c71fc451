"""Face keypoints (FACE5) carried from the readers to the standard Shelf/Campus head conversion.

Covers dispose.data.skeletons.to_face5, the readers' ``ViewDetections.face``, face triangulation
(dispose.solvers.pose_triangulation), the prediction file's optional "face" key
(dispose.pipeline.output), and the head conversion with ears (dispose.evaluation.joints14 / pcp).
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.data.frames import ViewDetections
from dispose.data.skeletons import BODY25, COCO17, FACE5, to_face5, to_panoptic15
from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import (coco17_to_14, panoptic15_face_to_14, panoptic15_face_to_coco17,
                                         panoptic15_to_14)
from dispose.evaluation.pcp import PcpEvaluator
from dispose.pipeline.output import FramePrediction, read_predictions, write_predictions
from dispose.assignment.types import Association
from dispose.solvers.pose_triangulation import has_face, triangulate_people
from solvers_scene import make_views, random_people


def test_to_face5_picks_named_joints(rng):
    b25 = rng.normal(size=(2, 25, 3))
    face = to_face5(b25, "body25")
    for k, name in enumerate(FACE5.joints):
        np.testing.assert_array_equal(face[:, k], b25[:, BODY25.index(name)])
    coco = rng.normal(size=(3, 17, 3))
    np.testing.assert_array_equal(to_face5(coco, "coco17"), coco[:, [COCO17.index(n) for n in FACE5.joints]])
    assert to_face5(rng.normal(size=(1, 15, 3)), "panoptic15") is None
    with pytest.raises(DisposeInputError):
        to_face5(rng.normal(size=(1, 17, 3)), "body25")


def test_shelf_reader_carries_body25_faces(data_root):
    from dispose.data.shelf import load_shelf_campus
    if not (data_root / "shelf" / "openpose_body25").is_dir():
        pytest.skip("Shelf BODY25 detections not present")
    frame = load_shelf_campus(data_root / "shelf", "shelf", frames=[300])[0]
    for v in frame.views:
        assert v.face is not None and v.face.shape == (v.num_detections, 5, 3)
        # the face nose is the Panoptic-15 nose of the same detection
        np.testing.assert_array_equal(v.face[:, 0], v.poses[:, 1])


def test_coco_reader_carries_faces(tmp_path, rng):
    from dispose.data.coco import read_coco_detections, write_coco_detections
    det = np.abs(rng.normal(size=(2, 17, 3))) * 100
    det[..., 2] = 0.8
    write_coco_detections(tmp_path, ["a"], {5: [det]})
    view = read_coco_detections(tmp_path, ["a"])[5][0]
    np.testing.assert_allclose(view.face, det[:, :5])
    np.testing.assert_allclose(view.poses, to_panoptic15(det, "coco17"))


def _faces_of(people: np.ndarray) -> np.ndarray:
    """Synthetic (P, 5, 3) face points near each person's nose (mm)."""
    nose = people[:, 1]
    offsets = np.array([[0, 0, 0], [40, 20, 20], [-40, 20, 20], [80, -40, 0], [-80, -40, 0]], float)
    return nose[:, None] + offsets[None]


def _views_with_faces(cams, people, rng, face_score=0.9):
    views = make_views(cams, people, rng, noise_px=0.0, shuffle=False)
    uv, _ = cams.project(torch.as_tensor(_faces_of(people)))
    out = []
    for v, det in enumerate(views):
        face = np.concatenate([uv[v].numpy(), np.full(uv.shape[1:3] + (1,), face_score)], -1)
        out.append(ViewDetections(poses=det.poses, person_ids=det.person_ids, face=face))
    return tuple(out)


def test_faces_are_triangulated_with_the_body(ring_cameras, rng):
    people = random_people(rng, 2)
    views = _views_with_faces(ring_cameras, people, rng, face_score=0.2)  # below the body threshold
    assoc = Association(edges=torch.tensor([[0] * 5, [1] * 5]), scores=torch.ones(2, dtype=torch.float64),
                        method="t")
    assert has_face(views)
    tri = triangulate_people(ring_cameras, views, assoc)
    np.testing.assert_allclose(tri.face, _faces_of(people), atol=1e-5)
    assert tri.face_valid.all() and tri.poses.shape == (2, 15, 3)
    # a view without faces switches them off
    no_face = (ViewDetections(poses=views[0].poses),) + views[1:]
    assert not has_face(no_face) and triangulate_people(ring_cameras, no_face, assoc).face is None


def test_head_uses_mid_ear_when_both_ears_valid(rng):
    p15 = rng.normal(scale=300.0, size=(3, 15, 3))
    face = rng.normal(scale=300.0, size=(3, 5, 3))
    valid = np.ones((3, 5), bool)
    valid[1, 3] = False  # person 1 lacks its left ear
    out = panoptic15_face_to_14(p15, face, valid, "shelf")
    coco = panoptic15_face_to_coco17(p15, face)
    np.testing.assert_allclose(out[[0, 2]], coco17_to_14(coco[[0, 2]], "shelf"))
    np.testing.assert_allclose(out[1], panoptic15_to_14(p15[1], "shelf"))
    np.testing.assert_allclose(out[..., :12, :], panoptic15_to_14(p15, "shelf")[..., :12, :])


def test_pcp_evaluator_uses_faces_for_the_standard_head_only(rng):
    from solvers_scene import TEMPLATE
    p15 = TEMPLATE[None].copy()
    face = _faces_of(p15)
    gt14 = coco17_to_14(panoptic15_face_to_coco17(p15, face), "shelf")
    with_face = PcpEvaluator(dataset="shelf")
    with_face.add_frame(p15, gt14, [0], pred_face=face, pred_face_valid=np.ones((1, 5), bool))
    assert with_face.result().actor_pcp[0] == 1.0
    release = PcpEvaluator(dataset="shelf", head_convention="dispose_release")
    release.add_frame(p15, gt14, [0], pred_face=face, pred_face_valid=np.ones((1, 5), bool))
    ref = PcpEvaluator(dataset="shelf", head_convention="dispose_release")
    ref.add_frame(p15, gt14, [0])
    assert release.result().part_pcp == ref.result().part_pcp  # the release convention ignores faces
    with pytest.raises(DisposeInputError):
        PcpEvaluator().add_frame(p15, gt14, [0], pred_face=face)  # face_valid missing


def test_prediction_file_face_roundtrip(tmp_path, rng):
    poses = rng.normal(size=(2, 15, 3)) * 100
    face = rng.normal(size=(2, 5, 3)) * 100
    fv = np.array([[1, 1, 0, 1, 1], [0, 0, 0, 0, 0]], bool)
    preds = [FramePrediction(7, poses, np.array([0.9, 0.8]), np.ones((2, 15), bool), face=face, face_valid=fv),
             FramePrediction.empty(8)]
    write_predictions(tmp_path / "p.json", preds, "test")
    back = read_predictions(tmp_path / "p.json")
    np.testing.assert_array_equal(back[0].face_valid, fv)
    np.testing.assert_allclose(back[0].face[fv], face[fv], atol=0.01)
    assert back[1].face is None
    # files without faces still read
    write_predictions(tmp_path / "q.json", [FramePrediction(1, poses, np.ones(2), np.ones((2, 15), bool))], "t")
    assert read_predictions(tmp_path / "q.json")[0].face is None


def test_min_score_filter_keeps_faces_aligned():
    from dispose.data.user_detections import _min_score
    poses = np.full((2, 15, 3), 0.9)
    poses[1, :, 2] = 0.1  # detection 1 falls below the threshold entirely
    face = np.full((2, 5, 3), 0.2)
    face[0, 3, 2] = 0.8
    out = _min_score((ViewDetections(poses=poses, face=face),), 0.5)[0]
    assert out.num_detections == 1 and out.face.shape == (1, 5, 3)
    assert out.face[0, 3, 2] == 0.8 and (out.face[0, [0, 1, 2, 4]] == 0).all()
