"""Keypoint-mode feature encoder."""
import pytest
import torch

from dispose.errors import ShapeError
from dispose.regression.encoder import FeatureEncoder, FeatureMaps, KeypointEncoderConfig, KeypointHeatmapEncoder


def test_levels_shapes_and_strides():
    enc = KeypointHeatmapEncoder(KeypointEncoderConfig.small())
    for V, H, W in [(1, 30, 41), (4, 97, 129)]:
        out = enc(torch.rand(V, 15, H, W))
        assert isinstance(out, FeatureMaps) and len(out.maps) == 3
        for level, m in enumerate(out.maps):
            assert m.shape == (V, 64, -(-H // 2 ** level), -(-W // 2 ** level))
        assert out.strides == (8.0, 16.0, 32.0)
    with pytest.raises(ShapeError):
        enc(torch.rand(2, 14, 16, 16))


def test_encode_keypoints_renders_on_an_image_covering_canvas():
    enc = KeypointHeatmapEncoder(KeypointEncoderConfig.small())
    size = torch.tensor([[1032.0, 776.0]]).expand(2, 2)
    assert enc.canvas_size(size) == (129, 97)
    kp = torch.rand(2, 3, 15, 3) * torch.tensor([1032.0, 776.0, 1.0])
    kp[1] = 0  # a view without detections
    out = enc.encode_keypoints(kp, size)
    assert out.maps[0].shape == (2, 64, 97, 129)
    out.maps[0].sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in enc.parameters() if p.grad is not None)


def test_interface_is_abstract():
    with pytest.raises(NotImplementedError):
        FeatureEncoder()(torch.zeros(1, 15, 4, 4))


def test_views_of_different_sizes_fill_the_whole_canvas():
    enc = KeypointHeatmapEncoder(KeypointEncoderConfig(out_channels=8, hidden_channels=8, num_levels=1))
    size = torch.tensor([[800.0, 600.0], [400.0, 300.0]])
    # the same relative image position (the centre of the bottom-right quadrant) in both views
    kp = torch.tensor([[[[599.5, 449.5, 1.0]] * 15], [[[299.5, 224.5, 1.0]] * 15]])
    captured = {}
    enc.stem.register_forward_hook(lambda m, i, o: captured.update(hm=i[0]))
    enc.encode_keypoints(kp, size)
    hm = captured["hm"]
    assert hm.shape == (2, 15, 150, 200)
    assert int(hm[0, 0].argmax()) == int(hm[1, 0].argmax())
