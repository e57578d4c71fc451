"""Stage II losses (paper Sec. 3.3 and App. A "Regression Supervision"; release: src/losses/custom/).

Dimension legend: A augmentation slots of the same frame (slot 0 = identity in the
release), V views, P person slots (aligned with the pseudo-label persons, so no
matching is needed), J joints. Pixels are each slot's (augmented) image pixels;
3D is world mm.

Terms, each applied to every decoder layer with the same weight (deep supervision):

- ``coord``: confidence-weighted L1 (px) between the *reprojected* refined 3D and the
  curated pseudo-2D, weight = score where score >= 0.3, normalised by 2 sum(w);
- ``heatmap``: asymmetric heatmap loss: Gaussians (sigma 2 heatmap px, sub-pixel
  centres) rendered at prediction and target, ``sum w ReLU(H_t - H_p)^2 / (sum w H W)``.
  The sum is evaluated on a window of ``window_sigmas`` sigma around each target (the
  target is ~0 elsewhere, so ReLU(H_t - H_p) is too). Heatmap px (:func:`heatmap_coords`): with
  ``heatmap_canvas = "actual"`` (ours, default) image px / stride, H, W the whole image's
  canvas; with ``"release"`` as the release: the image fitted (aspect kept, centred) into the
  network input ``release_input_size``, input px / stride, and H, W the fixed Panoptic canvas
  240 x 128 for every dataset (a latent bug of the release: for Shelf it leaves out the bottom
  of the input);
- ``anchor``: confidence-weighted L1 (mm) to the pseudo-3D (conf >= 0.3), normalised by 3 sum(w);
- ``affine``: mean |difference| (mm) of the refined 3D between every pair of slots;
- ``residual``: mean triangulation residual over triangulated joints (release: sigma_min;
  paper: sigma_min^2, ``residual_squared = True``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import torch

from dispose.checks import check_choice, check_shape
from dispose.regression.decoder import LayerOutput

HEATMAP_CANVAS_MODES = ("actual", "release")


@dataclass(frozen=True)
class LossConfig:
    """Stage II loss weights and constants; defaults are the release (configs/model/Pose.yaml)."""

    coord_weight: float = 1.0  # release: RefinedPseudoRegressionL1Loss
    heatmap_weight: float = 100.0  # release: RefinedPseudoRegressionL2Loss
    anchor_weight: float = 0.1  # release: AnchorL1Loss
    affine_weight: float = 1.0  # release: RefinedPseudoRegressionCrossAffineL1Loss
    residual_weight: float = 1e-4  # release: TriangulationResidualLoss
    conf_threshold: float = 0.3  # release: 2D weight = score if score >= 0.3
    anchor_conf_threshold: float = 0.3  # release: pseudo-3D confidence threshold
    heatmap_sigma: float = 2.0  # heatmap px, release
    # release: input px per heatmap px; "actual" (ours) applies it to image px (sigma 8 image px, where the
    # release's is 8 input px: 16.9 image px on a 1920 x 1080 Panoptic view, 10.3 on a 1032 x 776 Shelf view)
    heatmap_stride: float = 4.0
    heatmap_canvas: str = "actual"  # "actual" (ours: image px, whole-image canvas) or "release" (see module doc)
    release_canvas: tuple[int, int] = (240, 128)  # release default heatmap (W, H), used for every dataset
    # release configs/data: the network input (W, H) the images are fitted into, for "release" (Panoptic;
    # Shelf 800 x 608, Campus 800 x 640, MM-OR 768 x 576)
    release_input_size: tuple[int, int] = (960, 512)
    window_sigmas: float = 4.0  # heatmap-loss window half-width in sigmas (target < 3.4e-4 outside)
    residual_squared: bool = False  # release: sigma_min; paper: sigma_min^2

    def __post_init__(self) -> None:
        check_choice(self.heatmap_canvas, HEATMAP_CANVAS_MODES, "heatmap_canvas", "heatmap canvas")


@dataclass(frozen=True)
class Stage2Targets:
    """Pseudo labels of one frame, for A augmentation slots.

    Attributes:
        pseudo_2d: (A, V, P, J, 3) curated pseudo-2D ``(u_px, v_px, score)`` in each slot's pixels;
            person slots without a pseudo person are zero.
        image_size: (V, 2) ``(W, H)`` of the (augmented) images.
        person_valid: (P,) bool, slots with a pseudo person (release: person id != -1).
        pseudo_3d: optional (P, J, 4) pseudo-3D ``(x, y, z, conf)`` in world mm.
    """

    pseudo_2d: torch.Tensor
    image_size: torch.Tensor
    person_valid: torch.Tensor
    pseudo_3d: torch.Tensor | None = None


class Stage2Losses(NamedTuple):
    """total: weighted sum over terms and layers; parts: unweighted ``"{term}_{layer}"`` values."""

    total: torch.Tensor
    parts: dict[str, torch.Tensor]


def stack_slots(outputs_per_slot: Sequence[Sequence[LayerOutput]]) -> list[LayerOutput]:
    """[slot][layer] decoder outputs -> [layer] outputs whose tensors have a leading slot dim A."""
    num_layers = len(outputs_per_slot[0])
    return [LayerOutput(*(torch.stack(f) for f in zip(*(slot[t] for slot in outputs_per_slot))))
            for t in range(num_layers)]


def _safe_div(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    return torch.where(den > 0, num / den.clamp(min=1e-12), torch.zeros_like(num))


def coord_loss(pred_uv: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted L1 ``sum w |pred - target|_1 / (2 sum w)``; pred/target (*, 2) px, weight (*)."""
    err = (pred_uv - target).abs().sum(-1)
    return _safe_div((weight * err).sum(), 2 * weight.sum())


def heatmap_coords(uv: torch.Tensor, image_size: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """(*, 2) image px -> heatmap px (pixel centres at integers) of the loss's canvas (module doc).

    ``image_size``: ``(W, H)`` of each entry, broadcastable to ``uv``. ``"actual"``: ``(uv + 0.5) / s - 0.5``;
    ``"release"``: the centred, aspect-preserving fit into ``release_input_size`` first.
    """
    s = cfg.heatmap_stride
    if cfg.heatmap_canvas == "release":
        size = image_size.to(uv.dtype)
        inp = torch.tensor(cfg.release_input_size, dtype=uv.dtype, device=uv.device)
        fit = (inp / size).min(dim=-1, keepdim=True).values  # (*, 1) input px per image px
        return ((uv + 0.5 - size / 2) * fit + inp / 2) / s - 0.5
    return (uv + 0.5) / s - 0.5


def asymmetric_heatmap_loss(pred_hm: torch.Tensor, target_hm: torch.Tensor, weight: torch.Tensor,
                            canvas_size: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """``sum w ReLU(H_t - H_p)^2 / (sum w H_c W_c)`` of per-(person, joint) Gaussians, windowed.

    Args:
        pred_hm, target_hm: (*, 2) heatmap px of prediction and pseudo label (:func:`heatmap_coords`).
        weight: (*) target weights (0 drops a joint).
        canvas_size: (*, 2) ``(W_c, H_c)`` heatmap canvas of each entry, broadcastable.
        cfg: sigma and window width.
    """
    sig = cfg.heatmap_sigma
    r = int(math.ceil(cfg.window_sigmas * sig))
    k = torch.arange(-r, r + 1, dtype=pred_hm.dtype, device=pred_hm.device)
    base = torch.nan_to_num(target_hm.detach()).round()
    xs = base[..., 0, None] + k  # (*, K)
    ys = base[..., 1, None] + k
    size = canvas_size.to(pred_hm.dtype).expand(*pred_hm.shape[:-1], 2)
    in_x = (xs >= 0) & (xs <= size[..., 0, None] - 1)
    in_y = (ys >= 0) & (ys <= size[..., 1, None] - 1)

    def gauss(c: torch.Tensor) -> torch.Tensor:  # (*, K, K) rows y, columns x
        gx = torch.exp(-((xs - c[..., 0, None]) ** 2) / (2 * sig ** 2))
        gy = torch.exp(-((ys - c[..., 1, None]) ** 2) / (2 * sig ** 2))
        return gy[..., :, None] * gx[..., None, :]

    diff = torch.relu(gauss(target_hm) - gauss(pred_hm)) ** 2 * (in_y[..., :, None] & in_x[..., None, :])
    area = size[..., 0] * size[..., 1]
    return _safe_div((weight * diff.sum((-1, -2))).sum(), (weight * area).sum())


def anchor_loss(points: torch.Tensor, pseudo_3d: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted L1 ``sum w |X - Y|_1 / (3 sum w)``; points/pseudo_3d (*, 3) mm, weight (*)."""
    err = (points - pseudo_3d).abs().sum(-1)
    return _safe_div((weight * err).sum(), 3 * weight.sum())


def cross_affine_loss(points: torch.Tensor, person_valid: torch.Tensor) -> torch.Tensor:
    """Mean |X_a - X_b| (mm) over slot pairs a < b, valid persons, joints and coordinates.

    Args:
        points: (A, P, J, 3) refined 3D of the same persons seen through A augmentations.
        person_valid: (P,) bool.
    """
    A = points.shape[0]
    if A < 2:
        return points.new_zeros(())
    a, b = torch.triu_indices(A, A, offset=1, device=points.device)
    diff = (points[a] - points[b]).abs()  # (pairs, P, J, 3)
    m = person_valid.to(points.dtype)[None, :, None, None].expand_as(diff)
    return _safe_div((diff * m).sum(), m.sum())


def residual_loss(residual: torch.Tensor, mask: torch.Tensor, squared: bool) -> torch.Tensor:
    """Mean triangulation residual (or its square) over ``mask``."""
    r = residual ** 2 if squared else residual
    m = mask.to(residual.dtype)
    return _safe_div((r * m).sum(), m.sum())


def _canvas_sizes(image_size: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """(V, 2) heatmap canvas ``(W_c, H_c)`` of each view."""
    if cfg.heatmap_canvas == "release":
        return torch.tensor(cfg.release_canvas, dtype=image_size.dtype, device=image_size.device).expand(
            image_size.shape[0], 2)
    return (image_size / cfg.heatmap_stride).ceil()


def stage2_losses(outputs_per_layer: Sequence[LayerOutput], targets: Stage2Targets,
                  cfg: LossConfig = LossConfig()) -> Stage2Losses:
    """All Stage II terms for every layer.

    Args:
        outputs_per_layer: T layer outputs with a leading slot dim A (see :func:`stack_slots`;
            a single slot is ``stack_slots([decoder_outputs])``).
        targets: pseudo labels of the same A slots.
        cfg: weights and constants.

    Returns:
        :class:`Stage2Losses`.
    """
    dims: dict[str, int] = {}
    check_shape(targets.pseudo_2d, "A V P J 3", dims, "pseudo_2d")
    check_shape(targets.image_size, "V 2", dims, "image_size")
    check_shape(targets.person_valid, "P", dims, "person_valid")
    if targets.pseudo_3d is not None:
        check_shape(targets.pseudo_3d, "P J 4", dims, "pseudo_3d")
    pv = targets.person_valid.bool()
    score = targets.pseudo_2d[..., 2]
    w2d = torch.where(score >= cfg.conf_threshold, score, torch.zeros_like(score)) * pv[None, None, :, None]
    canvas = _canvas_sizes(targets.image_size, cfg)[None, :, None, None, :]  # (1, V, 1, 1, 2)
    view_size = targets.image_size[None, :, None, None, :]  # (1, V, 1, 1, 2) for heatmap_coords
    parts: dict[str, torch.Tensor] = {}
    total = targets.pseudo_2d.new_zeros(())
    for t, out in enumerate(outputs_per_layer):
        check_shape(out.reprojected, "A V P J 2", dims, f"layer {t} reprojected")
        w = w2d.to(out.reprojected.dtype) * out.reprojected_valid
        uv_t = targets.pseudo_2d[..., :2].to(out.reprojected.dtype)
        terms = {
            "coord": (cfg.coord_weight, coord_loss(out.reprojected, uv_t, w)),
            "heatmap": (cfg.heatmap_weight, asymmetric_heatmap_loss(
                heatmap_coords(out.reprojected, view_size, cfg), heatmap_coords(uv_t, view_size, cfg), w, canvas, cfg)),
            "affine": (cfg.affine_weight, cross_affine_loss(out.points, pv)),
            "residual": (cfg.residual_weight,
                         residual_loss(out.residual, out.triangulated & pv[None, :, None], cfg.residual_squared)),
        }
        if targets.pseudo_3d is not None:
            conf = targets.pseudo_3d[..., 3].to(out.points.dtype)
            wa = torch.where(conf >= cfg.anchor_conf_threshold, conf, torch.zeros_like(conf)) * pv[:, None]
            wa = wa[None].expand(out.points.shape[:-1])
            terms["anchor"] = (cfg.anchor_weight, anchor_loss(out.points, targets.pseudo_3d[..., :3].to(
                out.points.dtype)[None], wa))
        for name, (lam, value) in terms.items():
            parts[f"{name}_{t}"] = value
            total = total + lam * value
    return Stage2Losses(total, parts)
