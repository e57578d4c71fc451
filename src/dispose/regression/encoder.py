"""Per-view feature encoders for Stage II.

Every encoder maps the V views of one frame to a :class:`FeatureMaps`: a list of
(V, C, H_l, W_l) maps, each covering the whole image, with the stride of each
level in original-image pixels. The decoder samples them at normalised image
coordinates, so the maps' resolution is free.

Keypoint mode (this module): the inputs are heatmaps rendered from 2D detections
or candidates (:func:`dispose.data.heatmaps.render_heatmaps`), and
:class:`KeypointHeatmapEncoder` is a tiny CNN, cheap enough to train on a CPU.
Image backbones (release: a frozen SimpleBaseline ResNet-50 returning its three
deconv outputs at strides 4/8/16) implement the same :class:`FeatureEncoder`
interface in a later issue.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from dispose.data.heatmaps import render_heatmaps
from dispose.checks import check_shape


class FeatureMaps(NamedTuple):
    """Multi-scale per-view features.

    maps: L tensors (V, C, H_l, W_l), finest first.
    strides: L strides in original-image pixels (approximate when the image size is not a multiple).
    """

    maps: tuple[torch.Tensor, ...]
    strides: tuple[float, ...]


class FeatureEncoder(nn.Module):
    """Interface: ``forward(inputs (V, C_in, H, W)) -> FeatureMaps`` with ``out_channels`` channels per level."""

    out_channels: int
    num_levels: int

    def forward(self, inputs: torch.Tensor) -> FeatureMaps:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class KeypointEncoderConfig:
    """Keypoint-mode encoder.

    Attributes:
        num_joints: heatmap channels (Panoptic-15).
        out_channels: channels of every level (= decoder d_model).
        hidden_channels: width of the CNN's convolutions.
        num_levels: output levels; level l has stride ``canvas_stride * 2**l``. Release: 3 levels.
        canvas_stride: image pixels per input heatmap pixel (release heatmap stride: 4).
        sigma: Gaussian std of the rendered input heatmaps, canvas pixels.
    """

    num_joints: int = 15
    out_channels: int = 256  # release: 256-channel deconv levels
    hidden_channels: int = 32
    num_levels: int = 3  # release: deconv-3/2/1 at strides 4/8/16
    canvas_stride: int = 4  # release: heatmap stride 4
    sigma: float = 2.0

    @staticmethod
    def small() -> "KeypointEncoderConfig":
        """CPU preset matching :meth:`DecoderConfig.small` (64 channels, stride 8 canvas)."""
        return KeypointEncoderConfig(out_channels=64, hidden_channels=32, canvas_stride=8)


# ours: GroupNorm groups of the keypoint encoder's conv blocks (one group where the width is no multiple of it)
NORM_GROUPS = 8


def _conv_block(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    groups = NORM_GROUPS if c_out % NORM_GROUPS == 0 else 1
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
                         nn.GroupNorm(groups, c_out), nn.GELU())


class KeypointHeatmapEncoder(FeatureEncoder):
    """Tiny CNN over (V, J, H, W) keypoint heatmaps; level l is ``2**l`` times coarser than the input."""

    def __init__(self, cfg: KeypointEncoderConfig = KeypointEncoderConfig()):
        super().__init__()
        self.cfg = cfg
        self.out_channels = cfg.out_channels
        self.num_levels = cfg.num_levels
        c = cfg.hidden_channels
        self.stem = nn.Sequential(_conv_block(cfg.num_joints, c, 1), _conv_block(c, c, 1))
        self.down = nn.ModuleList([_conv_block(c, c, 2) for _ in range(cfg.num_levels - 1)])
        self.heads = nn.ModuleList([nn.Conv2d(c + cfg.num_joints, cfg.out_channels, 1)
                                    for _ in range(cfg.num_levels)])

    def forward(self, inputs: torch.Tensor) -> FeatureMaps:
        """inputs: (V, J, H, W) heatmaps -> :class:`FeatureMaps` of (V, out_channels, H/2^l, W/2^l)
        (channels-last memory format)."""
        check_shape(inputs, f"V {self.cfg.num_joints} H W", name="heatmaps")
        # channels-last: the fast layout of the CPU convolutions for these few channels
        inputs = inputs.contiguous(memory_format=torch.channels_last)
        x = self.stem(inputs)
        skip = inputs
        maps = []
        for level in range(self.num_levels):
            if level > 0:
                x = self.down[level - 1](x)
                skip = nn.functional.avg_pool2d(skip, 2, ceil_mode=True)[..., : x.shape[-2], : x.shape[-1]]
            maps.append(self.heads[level](torch.cat([x, skip], dim=1)))
        strides = tuple(float(self.cfg.canvas_stride * 2 ** level) for level in range(self.num_levels))
        return FeatureMaps(tuple(maps), strides)

    def canvas_size(self, image_size: torch.Tensor) -> tuple[int, int]:
        """``(W_c, H_c)`` input canvas for images of (V, 2) sizes (the largest view sets it)."""
        wh = (image_size.max(dim=0).values / self.cfg.canvas_stride).ceil().long()
        return int(wh[0]), int(wh[1])

    def encode_keypoints(self, keypoints: torch.Tensor, image_size: torch.Tensor) -> FeatureMaps:
        """Render (V, M, J, 3) ``(u_px, v_px, score)`` detections (or padded candidates) and encode them.

        A slot whose scores are all 0 is padding. The canvas has stride ``canvas_stride`` w.r.t. the
        largest view; a smaller view is stretched onto the whole canvas, so that every map covers its
        whole image (the decoder samples at coordinates normalised by each view's own size).
        The leading dimension may hold the views of several frames (B*V, frame-major) seen by
        the same cameras, with ``image_size`` repeated accordingly: every view is rendered and
        encoded on its own.
        """
        check_shape(keypoints, f"V M {self.cfg.num_joints} 3", {"V": int(image_size.shape[0])}, "keypoints")
        keypoints = keypoints.to(self.heads[0].weight.dtype)  # float32 as shipped; float64 for a double model
        size = image_size.to(keypoints.dtype)
        stretch = (size.max(dim=0).values / size)[:, None, None, :]  # (V, 1, 1, 2)
        keypoints = torch.cat([(keypoints[..., :2] + 0.5) * stretch - 0.5, keypoints[..., 2:]], dim=-1)
        heatmaps = render_heatmaps(keypoints, (keypoints[..., 2] > 0).any(-1), self.canvas_size(image_size),
                                   float(self.cfg.canvas_stride), self.cfg.sigma)
        return self(heatmaps)
