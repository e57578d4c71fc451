"""Differentiable Gaussian heatmaps on a pixel canvas, and the image-to-canvas map.

A *canvas* is a (H_c, W_c) grid covering a whole (W, H) image at a coarser
resolution (stride ``W / W_c``). Pixel centres follow OpenCV (the image spans
``[-0.5, W - 0.5]``), so image pixel ``u`` maps to canvas pixel
``(u + 0.5) * W_c / W - 0.5``.

Used by the keypoint-mode encoder (heatmap inputs rendered from 2D detections)
and by the asymmetric heatmap loss (:mod:`dispose.regression.losses`).

>>> import torch
>>> h = render_gaussians(torch.tensor([[2.0, 1.0]]), (5, 3), sigma=1.0)
>>> tuple(h.shape), float(h[0, 1, 2])
((1, 3, 5), 1.0)
"""
from __future__ import annotations

import torch


def image_to_canvas(uv_px: torch.Tensor, image_size: torch.Tensor, canvas_size: torch.Tensor) -> torch.Tensor:
    """Map image pixels to canvas pixels.

    Args:
        uv_px: (V, *, 2) image pixels.
        image_size: (V, 2) ``(W, H)`` of each image.
        canvas_size: (V, 2) or (2,) ``(W_c, H_c)`` of each canvas.

    Returns:
        (V, *, 2) canvas pixels.
    """
    V = uv_px.shape[0]
    shape = (V,) + (1,) * (uv_px.dim() - 2) + (2,)
    img = image_size.to(uv_px).reshape(shape)
    can = canvas_size.to(uv_px).expand(V, 2).reshape(shape)
    return (uv_px + 0.5) * can / img - 0.5


def render_gaussians(centres: torch.Tensor, canvas_size: tuple[int, int], sigma: float) -> torch.Tensor:
    """Unit-peak Gaussians ``exp(-|x - c|^2 / (2 sigma^2))`` on a full canvas (differentiable in ``centres``).

    Args:
        centres: (*, 2) sub-pixel centres in canvas pixels ``(x, y)``.
        canvas_size: ``(W_c, H_c)``.
        sigma: standard deviation in canvas pixels.

    Returns:
        (*, H_c, W_c).
    """
    W, H = int(canvas_size[0]), int(canvas_size[1])
    xs = torch.arange(W, dtype=centres.dtype, device=centres.device)
    ys = torch.arange(H, dtype=centres.dtype, device=centres.device)
    gx = torch.exp(-((xs - centres[..., 0, None]) ** 2) / (2 * sigma ** 2))  # (*, W)
    gy = torch.exp(-((ys - centres[..., 1, None]) ** 2) / (2 * sigma ** 2))  # (*, H)
    return gy[..., :, None] * gx[..., None, :]


def render_keypoint_heatmaps(keypoints: torch.Tensor, image_size: torch.Tensor, canvas_size: tuple[int, int],
                             sigma: float) -> torch.Tensor:
    """Per-joint heatmaps of 2D detections or candidates: max over instances of ``score * Gaussian``.

    Args:
        keypoints: (V, M, J, 3) ``(u_px, v_px, score)`` in image pixels; M detections (or
            candidate slots) per view; score 0 marks a missing joint.
        image_size: (V, 2) ``(W, H)``.
        canvas_size: ``(W_c, H_c)`` of the output.
        sigma: Gaussian std in canvas pixels.

    Returns:
        (V, J, H_c, W_c) heatmaps in [0, 1] (zeros where a view has no detections).
    """
    V, M, J, _ = keypoints.shape
    W_c, H_c = int(canvas_size[0]), int(canvas_size[1])
    if M == 0:
        return keypoints.new_zeros(V, J, H_c, W_c)
    size = torch.tensor([W_c, H_c], dtype=keypoints.dtype, device=keypoints.device)
    centres = image_to_canvas(keypoints[..., :2], image_size, size)  # (V, M, J, 2)
    score = keypoints[..., 2].clamp(min=0)
    score = torch.where(torch.isfinite(centres).all(-1), score, torch.zeros_like(score))
    g = render_gaussians(torch.nan_to_num(centres), (W_c, H_c), sigma)  # (V, M, J, H_c, W_c)
    return (g * score[..., None, None]).amax(dim=1)
