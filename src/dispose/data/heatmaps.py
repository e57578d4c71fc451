"""Gaussian joint heatmaps rendered from 2D detections: the one renderer of the project.

Stage I's node-feature canvas (:mod:`dispose.assignment.inputs`) and Stage II's keypoint-mode
encoder (:mod:`dispose.regression.encoder`) both draw their inputs with
:func:`render_heatmaps`, so that any 2D detector's output (COCO files, OpenPose candidates)
drives the networks exactly as in training.

Conventions: heatmap pixel ``i`` is centred at image pixel ``(i + 0.5) * stride - 0.5``
(the ``grid_sample(align_corners=False)`` convention of the feature sampling), so a keypoint
at image ``x`` peaks at heatmap ``(x + 0.5) / stride - 0.5``. Each person adds
``score * exp(-d^2 / (2 sigma^2))`` (``d`` in heatmap px) to its joints' maps; where people
overlap the blobs add and the sum is clamped to 1. Scores are clamped to [0, 1]; a joint with
score 0 or a person marked invalid draws nothing.

>>> import torch
>>> poses = torch.tensor([[[[41.5, 21.5, 0.5]]]])  # one view, one person, one joint
>>> hm = render_heatmaps(poses, torch.tensor([[True]]), (16, 12), stride=4.0, sigma=2.0)
>>> tuple(hm.shape), round(float(hm[0, 0, 5, 10]), 3)
((1, 1, 12, 16), 0.5)
"""
from __future__ import annotations

import torch

from dispose.checks import check_shape


def render_heatmaps(poses: torch.Tensor, valid: torch.Tensor, heatmap_size: tuple[int, int],
                    stride: float, sigma: float) -> torch.Tensor:
    """Render detections as per-joint Gaussian heatmaps (sum over persons, clamped to 1).

    The Gaussians are separable, so the per-person sum is one batched matrix product
    ``(H, N) @ (N, W)`` per view and joint.

    Args:
        poses: (V, N, J, 3) ``(x_px, y_px, score)`` in original-image px; score 0 = missing.
        valid: (V, N) bool, real detections.
        heatmap_size: (W_hm, H_hm).
        stride: image px per heatmap px.
        sigma: Gaussian std in heatmap px.

    Returns:
        (V, J, H_hm, W_hm) in [0, 1], in the dtype of ``poses``.
    """
    check_shape(poses, "V N J 3", None, "poses")
    W, H = heatmap_size
    xy = (poses[..., :2] + 0.5) / stride - 0.5  # heatmap px
    score = (poses[..., 2] * valid[..., None].to(poses.dtype)).clamp(0, 1)  # (V, N, J)
    gx = torch.arange(W, dtype=poses.dtype, device=poses.device)
    gy = torch.arange(H, dtype=poses.dtype, device=poses.device)
    ex = torch.exp(-(gx - xy[..., 0, None]) ** 2 / (2 * sigma**2))  # (V, N, J, W)
    ey = torch.exp(-(gy - xy[..., 1, None]) ** 2 / (2 * sigma**2)) * score[..., None]  # (V, N, J, H)
    return torch.einsum("vnjh,vnjw->vjhw", ey, ex).clamp(max=1.0)
