"""Stage II losses: hand-computed cases, zero at the target, the heatmap loss vs a dense reference."""
import math

import pytest
import torch

from dispose.errors import DisposeInputError
from dispose.regression.decoder import LayerOutput
from dispose.regression.losses import (LossConfig, Stage2Targets, anchor_loss, asymmetric_heatmap_loss,
                                       coord_loss, cross_affine_loss, heatmap_coords, residual_loss, stack_slots,
                                       stage2_losses)

CFG = LossConfig()


def _heatmap_loss(pred_uv, target_uv, weight, size, cfg=CFG):
    """The loss of image-px points on the "actual" canvas (image px / stride)."""
    image = torch.ones(2, dtype=pred_uv.dtype)  # "actual" does not read the image size
    return asymmetric_heatmap_loss(heatmap_coords(pred_uv, image, cfg), heatmap_coords(target_uv, image, cfg),
                                   weight, size, cfg)


def _dense_heatmap_loss(pred_uv, target_uv, weight, canvas_wh, cfg):
    """Full-canvas reference: render both Gaussians on the whole (H, W) canvas."""
    W, H = canvas_wh
    xs, ys = torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64)

    def render(uv):
        c = (uv + 0.5) / cfg.heatmap_stride - 0.5
        gx = torch.exp(-((xs - c[..., 0, None]) ** 2) / (2 * cfg.heatmap_sigma ** 2))
        gy = torch.exp(-((ys - c[..., 1, None]) ** 2) / (2 * cfg.heatmap_sigma ** 2))
        return gy[..., :, None] * gx[..., None, :]

    diff = torch.relu(render(target_uv) - render(pred_uv)) ** 2
    return (weight * diff.sum((-1, -2))).sum() / (weight.sum() * H * W)


def test_heatmap_window_matches_dense_rendering_and_uses_the_actual_canvas():
    g = torch.Generator().manual_seed(0)
    canvas = (64, 48)  # a 256 x 192 image at stride 4
    target = torch.rand(20, 2, generator=g, dtype=torch.float64) * torch.tensor([256.0, 192.0], dtype=torch.float64)
    pred = target + torch.randn(20, 2, generator=g, dtype=torch.float64) * 8
    w = torch.rand(20, generator=g, dtype=torch.float64)
    size = torch.tensor(canvas, dtype=torch.float64)
    ours = _heatmap_loss(pred, target, w, size)
    ref = _dense_heatmap_loss(pred, target, w, canvas, CFG)
    assert ours == pytest.approx(float(ref), rel=1e-4)
    # near the border, pixels outside the canvas do not count
    border = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
    assert _heatmap_loss(border + 9, border, torch.ones(1), size) == pytest.approx(
        float(_dense_heatmap_loss(border + 9, border, torch.ones(1), canvas, CFG)), rel=1e-4)


def test_heatmap_loss_does_not_penalise_predictions_where_the_target_is_zero():
    size = torch.tensor([100.0, 100.0], dtype=torch.float64)
    target = torch.tensor([[200.0, 200.0]], dtype=torch.float64)
    far = torch.tensor([[20.0, 20.0]], dtype=torch.float64)
    # a prediction far away costs only the missed target mass, nothing for itself
    missed = _dense_heatmap_loss(torch.tensor([[1e6, 1e6]], dtype=torch.float64), target, torch.ones(1),
                                 (100, 100), CFG)
    assert _heatmap_loss(far, target, torch.ones(1), size) == pytest.approx(float(missed), rel=1e-4)
    # a joint without a label (weight 0) is never penalised
    assert _heatmap_loss(far, target, torch.zeros(1), size) == 0
    assert _heatmap_loss(target, target, torch.ones(1), size) == 0


def test_coord_anchor_affine_residual_hand_computed():
    pred = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    target = torch.tensor([[3.0, 4.0], [10.0, 0.0]])
    assert coord_loss(pred, target, torch.tensor([0.5, 1.0])) == pytest.approx(0.5 * 7 / (2 * 1.5))
    assert coord_loss(pred, target, torch.zeros(2)) == 0
    X = torch.zeros(2, 3)
    Y = torch.tensor([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert anchor_loss(X, Y, torch.tensor([1.0, 1.0])) == pytest.approx(3 / 6)
    slots = torch.zeros(3, 2, 15, 3)
    slots[1] += 1.0
    valid = torch.tensor([True, False])
    # pairs (0,1), (0,2), (1,2): |diff| = 1, 0, 1 for the valid person
    assert cross_affine_loss(slots, valid) == pytest.approx(2 / 3)
    assert cross_affine_loss(slots[:1], valid) == 0
    r = torch.tensor([0.5, 2.0, 9.0])
    m = torch.tensor([True, True, False])
    assert residual_loss(r, m, squared=False) == pytest.approx(1.25)
    assert residual_loss(r, m, squared=True) == pytest.approx((0.25 + 4) / 2)


def _outputs(points, cams_uv, residual):
    """A fake single-layer output of A slots: points (A, P, J, 3), uv (A, V, P, J, 2)."""
    A, V, P, J, _ = cams_uv.shape
    ones = torch.ones(A, V, P, J, dtype=torch.bool)
    return [LayerOutput(points=points, reprojected=cams_uv, reprojected_valid=ones, refined_uv=cams_uv,
                        view_valid=ones, weights=torch.full((A, V, P, J), 1.0 / V), residual=residual,
                        triangulated=torch.ones(A, P, J, dtype=torch.bool), person_valid=torch.ones(A, P, dtype=bool))]


def _targets(uv, score, pseudo_3d, image_size):
    return Stage2Targets(pseudo_2d=torch.cat([uv, score[..., None]], -1), image_size=image_size,
                         person_valid=torch.ones(uv.shape[2], dtype=torch.bool), pseudo_3d=pseudo_3d)


def test_stage2_losses_zero_at_the_target_and_positive_otherwise():
    g = torch.Generator().manual_seed(0)
    A, V, P, J = 2, 3, 2, 15
    image_size = torch.tensor([[640.0, 480.0]]).expand(V, 2)
    uv = torch.rand(A, V, P, J, 2, generator=g) * torch.tensor([640.0, 480.0])
    score = torch.rand(A, V, P, J, generator=g)
    X = torch.randn(P, J, 3, generator=g) * 300
    pseudo_3d = torch.cat([X, torch.ones(P, J, 1)], -1)
    targets = _targets(uv, score, pseudo_3d, image_size)
    zero = stage2_losses(_outputs(X.expand(A, P, J, 3), uv, torch.zeros(A, P, J)), targets)
    assert set(zero.parts) == {f"{k}_0" for k in ("coord", "heatmap", "anchor", "affine", "residual")}
    assert float(zero.total) == 0
    off = stage2_losses(_outputs(X.expand(A, P, J, 3) + torch.randn(A, P, J, 3, generator=g) * 20,
                                 uv + torch.randn(A, V, P, J, 2, generator=g) * 3, torch.full((A, P, J), 0.1)),
                        targets)
    assert all(float(v) > 0 for v in off.parts.values())
    expected = sum(getattr(CFG, f"{k}_weight") * off.parts[f"{k}_0"]
                   for k in ("coord", "heatmap", "anchor", "affine", "residual"))
    assert float(off.total) == pytest.approx(float(expected))


def test_low_confidence_joints_are_ignored_and_canvas_modes_differ():
    V, P, J = 1, 1, 15
    image_size = torch.tensor([[1920.0, 1080.0]])
    uv = torch.full((1, V, P, J, 2), 400.0)
    pred = uv + 6.0
    low = _targets(uv, torch.full((1, V, P, J), 0.29), None, image_size)
    out = _outputs(torch.zeros(1, P, J, 3), pred, torch.zeros(1, P, J))
    assert float(stage2_losses(out, low).parts["coord_0"]) == 0
    high = _targets(uv, torch.full((1, V, P, J), 0.9), None, image_size)
    actual = stage2_losses(out, high).parts["heatmap_0"]
    release = stage2_losses(out, high, LossConfig(heatmap_canvas="release")).parts["heatmap_0"]
    # "actual": the 6 px error is 1.5 heatmap px on a 480 x 270 canvas; "release": the 1920 x 1080 view is fitted
    # into 960 x 512 (x 512 / 1080), so it is 0.71 heatmap px on the 240 x 128 canvas (float32 and the window:
    # within 0.5 %)
    one_px = LossConfig(heatmap_stride=1.0)  # the dense reference then takes heatmap px
    centre = torch.tensor([[100.0, 100.0]], dtype=torch.float64)
    for got, err, canvas in ((actual, 6 / 4, (480, 270)), (release, 6 * 512 / 1080 / 4, (240, 128))):
        ref = _dense_heatmap_loss(centre + err, centre, torch.ones(1), canvas, one_px)
        assert float(got) == pytest.approx(float(ref), rel=5e-3)
    with pytest.raises(DisposeInputError):
        LossConfig(heatmap_canvas="panoptic")


def test_release_heatmap_coords_fit_the_image_into_the_network_input():
    """The release's heatmap px: image fitted into 960 x 512 (aspect kept, centred), then / 4."""
    cfg = LossConfig(heatmap_canvas="release")
    pano = torch.tensor([1920.0, 1080.0], dtype=torch.float64)
    corners = torch.tensor([[-0.5, -0.5], [1919.5, 1079.5], [959.5, 539.5]], dtype=torch.float64)
    f = 512 / 1080  # height-limited: 910 x 512 of the 960 x 512 input, 25 px of padding each side
    want = torch.tensor([[(480 - 960 * f) / 4, 0.0], [(480 + 960 * f) / 4, 128.0], [120.0, 64.0]],
                        dtype=torch.float64) - 0.5
    torch.testing.assert_close(heatmap_coords(corners, pano, cfg), want)
    # Shelf (1032 x 776) with its own input size 800 x 608: width-limited, the whole 200 x 152 heatmap
    shelf = LossConfig(heatmap_canvas="release", release_input_size=(800, 608))
    far = torch.tensor([[1031.5, 775.5]], dtype=torch.float64)
    got = heatmap_coords(far, torch.tensor([1032.0, 776.0], dtype=torch.float64), shelf)
    torch.testing.assert_close(got, torch.tensor([[200.0, 76 + 776 * 800 / 1032 / 8]], dtype=torch.float64) - 0.5)
    # "actual" is image px / 4 whatever the size
    torch.testing.assert_close(heatmap_coords(corners, pano, CFG), (corners + 0.5) / 4 - 0.5)


def test_stack_slots_adds_a_leading_slot_dimension():
    uv = torch.zeros(1, 2, 3, 15, 2)
    layer = _outputs(torch.zeros(1, 3, 15, 3), uv, torch.zeros(1, 3, 15))[0]
    single = LayerOutput(*(f[0] for f in layer))
    stacked = stack_slots([[single, single], [single, single]])
    assert len(stacked) == 2 and stacked[0].points.shape == (2, 3, 15, 3)
    assert stacked[1].reprojected.shape == (2, 2, 3, 15, 2)
    assert math.isclose(float(cross_affine_loss(stacked[0].points, torch.ones(3, dtype=bool))), 0.0)
