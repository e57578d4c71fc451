"""Tests of dispose.evaluation.stage2_eval, the Stage II experiment driver (dispose.experiments.stage2) and `<solver>+stage2`."""
import numpy as np
import pytest

from dispose.data.skeletons import PANOPTIC15, SHELF14
from dispose.errors import DisposeInputError
from dispose.evaluation.joints14 import PANOPTIC15_TO_14_LIMBS
from dispose.evaluation.stage2_eval import (Shelf14ToPanopticConfig, gt_identity_edges, gt_root_slots,
                                            shelf14_to_panoptic15, shelf_training_pose_frames, synthetic_eval_frames)
from dispose.experiments.stage2 import Row, gt_root_method, pcp_table, pose_table, run_rows


@pytest.fixture(scope="module")
def frames():
    return synthetic_eval_frames(2, seed=7)


@pytest.fixture(scope="module")
def refiner():
    from dispose.regression.refiner import make_stage2_refiner
    return make_stage2_refiner(threads=2)


def test_shelf14_to_panoptic15_hand_computed(rng):
    poses14 = rng.normal(0, 500, size=(3, 14, 3))
    p15 = shelf14_to_panoptic15(poses14, Shelf14ToPanopticConfig(nose_fraction=0.25))
    assert p15.shape == (3, 15, 3)
    # the 12 limb joints come back in Shelf order through the evaluation's own Panoptic-15 -> 14 map
    np.testing.assert_allclose(p15[:, list(PANOPTIC15_TO_14_LIMBS)], poses14[:, :12])
    bottom, top = poses14[:, SHELF14.index("bottom_head")], poses14[:, SHELF14.index("top_head")]
    np.testing.assert_allclose(p15[:, PANOPTIC15.index("neck")], bottom)
    np.testing.assert_allclose(p15[:, PANOPTIC15.index("nose")], bottom + 0.25 * (top - bottom))
    hips = poses14[:, [SHELF14.index("l_hip"), SHELF14.index("r_hip")]].mean(1)
    np.testing.assert_allclose(p15[:, PANOPTIC15.root], hips)


def test_shelf14_to_panoptic15_refuses_bad_shape():
    with pytest.raises(DisposeInputError):
        shelf14_to_panoptic15(np.zeros((2, 15, 3)))


def test_gt_identity_edges_and_roots(frames):
    f = frames[0]
    edges = gt_identity_edges(f)
    assert edges.shape == (f.gt.num_people, f.num_views)
    for v, det in enumerate(f.views):
        for p in range(f.gt.num_people):
            if edges[p, v] >= 0:
                assert det.person_ids[edges[p, v]] == p
        assert (edges[:, v] >= 0).sum() == (np.asarray(det.person_ids) >= 0).sum()
    clean = gt_root_slots(f, 0.0, np.random.default_rng(0))
    np.testing.assert_allclose(clean.roots, f.gt.poses[:, PANOPTIC15.root])
    noisy = gt_root_slots(f, 100.0, np.random.default_rng(0))
    assert 20 < np.abs(noisy.roots - clean.roots).mean() < 300
    assert (gt_root_slots(f, 0.0, np.random.default_rng(0), with_edges=False).edges == -1).all()


def test_gt_root_method_recovers_people(frames, refiner):
    f = frames[0]
    pred = gt_root_method(refiner, 0.0)(f)
    assert pred.poses.shape == (f.gt.num_people, 15, 3)
    err = np.linalg.norm(pred.poses - f.gt.poses, axis=-1).mean()
    assert err < 80.0  # anchored on the GT-identity detections: near the DLT of noisy detections


def test_stage2_on_solver_method_keeps_association(frames):
    from dispose.cli.main import METHODS
    from dispose.pipeline.methods import METHOD_NAMES, make_method
    assert {"mvpose+stage2", "compose+stage2"} <= set(METHODS) & set(METHOD_NAMES)
    base, refined = make_method("mvpose"), make_method("mvpose+stage2")
    for f in frames:
        a, b = base(f), refined(f)
        np.testing.assert_array_equal(a.edges, b.edges)
        np.testing.assert_array_equal(a.scores, b.scores)
        assert b.poses.shape == a.poses.shape
        assert np.abs(b.poses - a.poses).max() > 0  # Stage II moved the joints
        assert np.linalg.norm(b.poses - a.poses, axis=-1).mean() < 100.0


def test_tables_format_every_row(frames):
    from dispose.pipeline.methods import make_method
    res = run_rows([Row("mvpose", make_method("mvpose")), Row("oracle", make_method("oracle"))], frames)
    table = pose_table(res).splitlines()
    assert len(table) == 4 and table[2].startswith("| mvpose |") and table[0].count("|") == table[2].count("|")
    with pytest.raises(AttributeError):  # Panoptic-15 scores have no PCP
        pcp_table(res, "voxelpose")


def test_shelf_training_frames_are_training_split(data_root):
    with pytest.raises(DisposeInputError):
        shelf_training_pose_frames(data_root / "shelf", frames=[299, 300])
    fr = shelf_training_pose_frames(data_root / "shelf", frames=range(2000, 2006))
    assert fr and all(f.index not in range(300, 601) for f in fr)
    f = fr[0]
    assert f.gt.joint_set == "panoptic15" and f.num_views == 5
    assert all(v.person_ids is not None for v in f.views)  # simulated, so the identities are known
    assert sum((np.asarray(v.person_ids) >= 0).sum() for v in f.views) >= 2
