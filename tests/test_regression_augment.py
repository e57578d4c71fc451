"""Affine view augmentation folded into the cameras (K' = A K)."""
import math

import pytest
import torch

from dispose.data.heatmaps import render_heatmaps
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate
from dispose.regression.augment import (AugmentConfig, augment_cameras, augment_keypoints, sample_affine,
                                        sample_slot_affines, similarity_about, transform_points, warp_maps)
from ring_rigs import ring_cams


def _distorted_ring(V=4):
    cams = ring_cams(V, 900.0, (800, 600))
    dist = torch.tensor([[-0.2, 0.05, 1e-3, -2e-3, 0.01, 0.0, 0.0, 0.0]], dtype=torch.float64).expand(V, 8)
    K = cams.K.clone()
    K[:, 1, 1] *= 1.05  # non-square pixels
    K[:, 0, 1] = 0.5  # skew
    return Cameras(K=K, R=cams.R, t=cams.t, dist=dist.clone(), image_size=cams.image_size)


def _random_affines(V, gen):
    return torch.stack([similarity_about(torch.tensor([400.0, 300.0], dtype=torch.float64),
                                         torch.tensor(0.6 * (v + 1) - 1.0, dtype=torch.float64),
                                         torch.tensor(0.8 + 0.1 * v, dtype=torch.float64)) for v in range(V)])


def test_projecting_with_augmented_cameras_equals_augmenting_projections():
    cams = _distorted_ring()
    A = _random_affines(4, None)
    X = torch.randn(30, 3, dtype=torch.float64) * 400 + torch.tensor([0.0, 0.0, 1000.0], dtype=torch.float64)
    uv, depth = cams.project(X)
    uv_aug, depth_aug = augment_cameras(cams, A).project(X)
    assert torch.allclose(uv_aug, transform_points(uv, A), atol=1e-9)
    assert torch.allclose(depth_aug, depth)


def test_triangulation_with_augmented_cameras_is_exact_under_rotation():
    cams = _distorted_ring()
    A = _random_affines(4, None)
    aug = augment_cameras(cams, A)
    assert aug.K[:, 1, 0].abs().min() > 1  # rotation makes K' non-triangular
    X = torch.randn(20, 3, dtype=torch.float64) * 400 + torch.tensor([0.0, 0.0, 1000.0], dtype=torch.float64)
    uv_aug, _ = aug.project(X)
    res = triangulate(aug, uv_aug)
    assert torch.allclose(res.points, X, atol=1e-5)
    rays = aug.pixels_to_normalized(uv_aug)
    assert torch.allclose(rays, cams.pixels_to_normalized(cams.project(X)[0]), atol=1e-9)


def test_release_sampling_ranges_and_identity_slot():
    cfg = AugmentConfig()
    gen = torch.Generator().manual_seed(0)
    size = torch.tensor([1032.0, 776.0])
    scales, angles = [], []
    for _ in range(400):
        A = sample_affine(size, cfg, gen)
        s = math.sqrt(float(torch.det(A[:2, :2])))
        scales.append(s)
        angles.append(math.degrees(math.atan2(float(A[1, 0]), float(A[0, 0]))))
        centre = torch.tensor([(1032 - 1) / 2, (776 - 1) / 2, 1.0], dtype=torch.float64)
        assert torch.allclose(A @ centre, centre)  # about the image centre
    scales, angles = torch.tensor(scales), torch.tensor(angles)
    assert scales.min() >= 1 - 0.35 / 2 - 1e-9 and scales.max() <= 1.35 + 1e-9
    assert angles.abs().max() <= 45 + 1e-9
    assert 0.35 < float((angles != 0).float().mean()) < 0.65  # rotation with probability 0.5
    assert 0.35 < float(((scales - 1).abs() > 1e-12).float().mean()) < 0.65
    slots = sample_slot_affines(size.expand(3, 2), cfg, gen)
    assert slots.shape == (3, 3, 3, 3)
    assert torch.equal(slots[0], torch.eye(3, dtype=torch.float64).expand(3, 3, 3))


def test_paper_sampling_always_augments():
    cfg = AugmentConfig(mode="paper")
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):
        A = sample_affine(torch.tensor([640.0, 480.0]), cfg, gen)
        s = math.sqrt(float(torch.det(A[:2, :2])))
        assert 0.65 - 1e-9 <= s <= 1.35 + 1e-9 and abs(s - 1) > 0
    with pytest.raises(DisposeInputError):
        AugmentConfig(mode="flip")


def test_keypoints_leaving_the_image_become_invisible_and_slots_keep_a_person():
    size = torch.tensor([[640.0, 480.0]])
    kp = torch.tensor([[[[320.0, 240.0, 0.9], [630.0, 10.0, 0.8]]]])  # (1, 1, 2, 3)
    A = similarity_about(torch.tensor([319.5, 239.5], dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64),
                         torch.tensor(1.3, dtype=torch.float64))[None]
    out = augment_keypoints(kp, A, size)
    assert out[0, 0, 0, 2] == pytest.approx(0.9) and out[0, 0, 1, 2] == 0
    # a person right at the border: every sampled slot must keep it visible
    edge = torch.tensor([[[[5.0, 5.0, 1.0], [8.0, 6.0, 1.0]]]])
    slots = sample_slot_affines(size, AugmentConfig(num_slots=6), torch.Generator().manual_seed(3), edge)
    for a in range(6):
        assert (augment_keypoints(edge, slots[a], size)[..., 2] > 0).any()


def test_warping_rendered_heatmaps_matches_rendering_warped_keypoints():
    size = torch.tensor([[640.0, 480.0]])
    kp = torch.tensor([[[[300.0, 200.0, 1.0], [420.0, 330.0, 1.0]]]])
    A = similarity_about(torch.tensor([319.5, 239.5], dtype=torch.float64), torch.tensor(0.4, dtype=torch.float64),
                         torch.tensor(1.2, dtype=torch.float64))[None]
    valid = torch.ones(1, 1, dtype=torch.bool)
    hm = render_heatmaps(kp, valid, (160, 120), 4.0, 2.0)
    warped = warp_maps(hm, A, size)
    direct = render_heatmaps(augment_keypoints(kp, A, size), valid, (160, 120), 4.0, 2.0)
    for j in range(2):
        pw = divmod(int(warped[0, j].argmax()), 160)
        pd = divmod(int(direct[0, j].argmax()), 160)
        assert abs(pw[0] - pd[0]) <= 1 and abs(pw[1] - pd[1]) <= 1


def test_decoder_on_augmented_slots_agrees_in_world_frame_with_zero_offsets():
    from torch import nn

    from dispose.regression.decoder import DecoderConfig, HypergraphPoseDecoder
    from dispose.regression.losses import cross_affine_loss, stack_slots

    dec = HypergraphPoseDecoder(DecoderConfig.small(num_layers=1, hg_modes=(("node", "edge"),))).eval()
    nn.init.zeros_(dec.layers[0].head.offset.weight)
    nn.init.zeros_(dec.layers[0].head.offset.bias)
    cams = _distorted_ring()
    slots = sample_slot_affines(cams.image_size, AugmentConfig(mode="paper"), torch.Generator().manual_seed(0))
    roots = torch.tensor([[0.0, 0.0, 900.0], [300.0, -200.0, 900.0]])
    maps = [torch.randn(4, 64, 12 // 2 ** lv, 16 // 2 ** lv) for lv in range(3)]
    with torch.no_grad():
        outs = [dec(augment_cameras(cams, slots[a]), maps, roots) for a in range(3)]
    stacked = stack_slots(outs)[0]
    assert float(cross_affine_loss(stacked.points, torch.ones(2, dtype=torch.bool))) < 1e-6
    assert torch.allclose(stacked.reprojected[1], transform_points(stacked.reprojected[0], slots[1]), atol=1e-6)
