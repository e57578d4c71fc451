"""Stage II on top of a base method: which joints Stage II may replace (pipeline.refine + Stage2Refiner)."""
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from dispose.data.frames import Frame, ViewDetections
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.refine import refine_prediction, refine_predictions, with_stage2
from dispose.regression.model import Stage2Config, Stage2Model, with_decoder
from dispose.regression.refiner import Stage2Refiner, anchored_views
from dispose.regression.prior import place_prior
from dispose.solvers.anatomy import PANOPTIC15_BONES
from ring_rigs import ring_cams

torch.set_num_threads(1)

L_ELBOW, L_WRIST, L_KNEE, L_ANKLE = 4, 5, 7, 8


def _model() -> Stage2Model:
    """An untrained fast Stage II whose heads are zero: every layer is the score-weighted DLT of the anchors."""
    torch.manual_seed(0)
    model = Stage2Model(with_decoder(Stage2Config.fast(), dropout=0.0))
    for layer in model.decoder.layers:
        for lin in (layer.head.offset, layer.head.logit):
            nn.init.zeros_(lin.weight)
        nn.init.zeros_(layer.head.offset.bias)
    return model.eval()


def _frame(V=4, P=2, seed=0):
    """Frame whose person 0 has its left wrist in view 0 only and its left ankle in no view; base prediction."""
    g = torch.Generator().manual_seed(seed)
    cams = ring_cams(V, 500.0, (640, 480), 900.0)
    roots = torch.tensor([[-600.0, 0.0, 900.0], [600.0, 100.0, 900.0]], dtype=torch.float64)[:P]
    poses = place_prior(roots) + 30 * torch.randn(P, 15, 3, generator=g, dtype=torch.float64)
    uv, _ = cams.project(poses)
    score = torch.full((V, P, 15), 0.9, dtype=torch.float64)
    score[1:, 0, L_WRIST] = 0.0
    score[:, 0, L_ANKLE] = 0.0
    det = torch.cat([uv, score[..., None]], -1).numpy()  # (V, P, 15, 3)
    frame = Frame(0, cams, tuple(ViewDetections(det[v]) for v in range(V)))
    edges = np.tile(np.arange(P)[:, None], (1, V))
    base_poses = poses.numpy() + 15.0  # the base method's (slightly off) poses
    valid = np.ones((P, 15), bool)
    valid[0, [L_WRIST, L_ANKLE]] = False  # completed / imputed by the base pipeline
    base = FramePrediction(0, base_poses, np.array([0.9, 0.8]), valid, edges)
    return frame, base, det


def test_anchored_views_counts_scores_above_threshold():
    a = np.zeros((3, 1, 15, 3))
    a[:, 0, 0, 2] = [0.9, 0.3, 0.29]
    a[0, 0, 1, 2] = 1.0
    n = anchored_views(torch.as_tensor(a), 0.3)
    assert n.shape == (1, 15) and n[0, 0] == 2 and n[0, 1] == 1 and n[0, 2:].sum() == 0


def test_stage2_keeps_only_multi_view_joints_and_recompletes_single_view_ones():
    frame, base, det = _frame()
    model = _model()
    out = Stage2Refiner(model)(frame, base)
    old = Stage2Refiner(model, min_anchored_views=0)(frame, base)
    # joints of >= 2 associated views: Stage II's own points, triangulated
    two = np.ones((2, 15), bool)
    two[0, [L_WRIST, L_ANKLE]] = False
    np.testing.assert_allclose(out.poses[two], old.poses[two])
    assert out.valid[two].all()
    # no associated view: the base pose, not triangulated
    np.testing.assert_allclose(out.poses[0, L_ANKLE], base.poses[0, L_ANKLE])
    assert not out.valid[0, L_ANKLE] and not out.valid[0, L_WRIST]
    # one associated view: on that view's ray, at the mean bone length from Stage II's elbow
    c = frame.cameras.centers().numpy()[0]
    ray = frame.cameras.pixels_to_rays(torch.as_tensor(det[0, 0, L_WRIST, :2])[None, None].expand(4, 1, 2))
    d = ray.numpy()[0, 0]
    x = out.poses[0, L_WRIST]
    assert np.linalg.norm(np.cross(x - c, d)) < 1e-6
    bone = next(b for b in PANOPTIC15_BONES if (b.a, b.b) == (L_ELBOW, L_WRIST))
    elbow = out.poses[0, L_ELBOW]
    off = np.linalg.norm(np.cross(elbow - c, d))  # the ray passes this far from the elbow
    assert off < bone.mean_mm and abs(np.linalg.norm(x - elbow) - bone.mean_mm) < 1e-6
    assert not np.allclose(x, base.poses[0, L_WRIST])


def test_without_single_view_completion_the_base_joint_is_kept():
    frame, base, _ = _frame()
    out = Stage2Refiner(_model(), complete_single_view=False)(frame, base)
    np.testing.assert_allclose(out.poses[0, [L_WRIST, L_ANKLE]], base.poses[0, [L_WRIST, L_ANKLE]])


def test_refine_prediction_keeps_scores_edges_and_rootless_people():
    frame, base, _ = _frame()
    refiner = Stage2Refiner(_model())
    valid = base.valid.copy()
    valid[1, [2, 6, 12]] = False  # person 1: no mid-hip, no hips -> no root
    pred = FramePrediction(0, base.poses, base.scores, valid, base.edges)
    out = refine_prediction(frame, pred, refiner)
    np.testing.assert_array_equal(out.scores, pred.scores)
    np.testing.assert_array_equal(out.edges, pred.edges)
    np.testing.assert_allclose(out.poses[1], pred.poses[1])  # no root: the base pose
    direct = refiner(frame, FramePrediction(0, pred.poses[:1], pred.scores[:1], valid[:1], pred.edges[:1]))
    np.testing.assert_allclose(out.poses[0], direct.poses[0])
    np.testing.assert_array_equal(out.valid[0], valid[0] | direct.valid[0])
    assert with_stage2(lambda f: pred, refiner)(frame).poses.shape == (2, 15, 3)



def test_refiner_leaves_the_callers_thread_count():
    import torch

    from dispose.regression.refiner import make_stage2_refiner
    from dispose.data.synthetic import SceneConfig, generate_frames
    f = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=2), 1)[0]
    before = torch.get_num_threads()
    make_stage2_refiner(threads=1)(f, f.gt.poses)
    assert torch.get_num_threads() == before


def test_batched_refinement_equals_frame_by_frame():
    """Frames of two rigs, an empty prediction and a rootless person: refine_predictions == per frame."""
    (f0, b0, _), (f1, b1, _), (f2, b2, _) = _frame(4, seed=0), _frame(3, seed=1), _frame(4, seed=2)
    valid = b2.valid.copy()
    valid[1, [2, 6, 12]] = False  # no root
    b2 = FramePrediction(0, b2.poses, b2.scores, valid, b2.edges)
    empty = FramePrediction(0, np.zeros((0, 15, 3)), np.zeros(0), np.zeros((0, 15), bool), np.zeros((0, 4), int))
    frames, preds = [f0, f1, f0, f2], [b0, b1, empty, b2]
    refiner = Stage2Refiner(_model(), batch_frames=3)
    batch = refine_predictions(frames, preds, refiner)
    assert batch[2] is empty
    for f, p, out in zip(frames, preds, batch):
        one = refine_prediction(f, p, refiner)
        assert np.abs(out.poses - one.poses).max() < 1e-2 if len(p.poses) else out.poses.shape == (0, 15, 3)
        np.testing.assert_array_equal(out.valid, one.valid)
    method = with_stage2(SimpleNamespace(predict_batch=lambda fs: preds), refiner)
    assert [o.poses.shape for o in method.predict_batch(frames)] == [o.poses.shape for o in batch]


def test_without_outlier_anchors_zeroes_only_far_joints_of_triangulated_input_joints():
    from dispose.regression.refiner import without_outlier_anchors
    frame, base, det = _frame()
    anchors = torch.as_tensor(det)  # (V, P, J, 3): the projections of the true poses
    poses = base.poses - 15.0  # the true poses: anchors fit them exactly
    far = anchors.clone()
    far[0, 0, 3, :2] += 200.0  # one gross error
    far[1, 1, 9, :2] += 40.0  # one within the limit
    far[2, 0, L_WRIST, :2] += 200.0  # a joint the input did not triangulate: nothing to compare with
    far[2, 0, L_WRIST, 2] = 0.9
    out = without_outlier_anchors(frame.cameras, far, poses, base.valid, 64.0)
    changed = (out != far).any(-1)
    assert changed.sum() == 1 and changed[0, 0, 3] and (out[0, 0, 3] == 0).all()
    assert without_outlier_anchors(frame.cameras, far[:, :0], poses[:0], base.valid[:0], 64.0).shape[1] == 0


def test_an_outlier_anchor_does_not_pull_stage2():
    """The zero-head model is the score-weighted DLT of its anchors: an anchor 300 px off in one of four views
    pulls that joint unless it is left out; a joint whose two anchors disagree is not called triangulated."""
    frame, base, det = _frame()
    bad = det.copy()
    bad[0, 1, 3, :2] += 300.0  # person 1, l_shoulder, view 0
    bad[0, 1, 9, :2] += 300.0  # person 1, r_shoulder: the input did not triangulate it
    bad[1:3, 1, 9, 2] = 0.0  # ... and only views 0 and 3 have it
    frame = Frame(0, frame.cameras, tuple(ViewDetections(bad[v]) for v in range(len(bad))))
    valid = base.valid.copy()
    valid[1, 9] = False
    base = FramePrediction(0, base.poses, base.scores, valid, base.edges)
    truth = base.poses - 15.0
    kept = Stage2Refiner(_model(), outlier_anchor_px=0.0)(frame, base)
    screened = Stage2Refiner(_model())(frame, base)
    assert np.linalg.norm(kept.poses[1, 3] - truth[1, 3]) > 50.0 and kept.valid[1, 9]
    assert np.linalg.norm(screened.poses[1, 3] - truth[1, 3]) < 5.0 and screened.valid[1, 3]
    assert not screened.valid[1, 9]  # two disagreeing anchors: not trusted
    others = np.ones((2, 15), bool)
    others[1, [3, 9]] = False
    np.testing.assert_allclose(screened.poses[others], kept.poses[others], atol=1e-6)


def test_shipped_dispose_ignores_one_wrong_keypoint():
    """A fresh-user audit: one joint of one detection moved outside the image pulled the shipped Stage II's
    joint by 0.35-5.8 m (Stage I's triangulation: within 10 mm); it now leaves the poses as they were."""
    from dataclasses import replace

    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.pipeline.methods import PipelineConfig, make_method
    frame = generate_frames(SceneConfig(num_people=(3, 3), num_views=5, seed=2), 1)[0]

    def worst_error(method, where=None):
        views = list(frame.views)
        if where is not None:
            poses = views[0].poses.copy()
            poses[0, 3, :2] = where  # the l_shoulder of view 0's first detection
            views[0] = replace(views[0], poses=poses)
        pred = method(replace(frame, views=tuple(views)))
        d = np.linalg.norm(pred.poses[:, None] - frame.gt.poses[None], axis=-1)  # (P, G, J)
        err = d[np.arange(len(d)), d.mean(-1).argmin(1)]
        return np.sort(np.where(pred.valid, err, 0.0).max(1))  # per person, worst triangulated joint, mm

    method = make_method("dispose")
    clean = worst_error(method)
    width = float(frame.cameras.image_size[0, 0])
    for where in ((width + 120.0, 400.0), (1e5, 1e5), (-500.0, -500.0)):
        assert np.abs(worst_error(method, where) - clean).max() < 10.0, where
    trusting = make_method("dispose", PipelineConfig(stage2_outlier_anchor_px=0.0))
    assert np.abs(worst_error(trusting, (-500.0, -500.0)) - clean).max() > 300.0  # as before
