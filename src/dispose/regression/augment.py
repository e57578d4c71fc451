"""Random 2D affine augmentation of views, applied consistently to inputs and cameras.

An image-plane affine ``u' = A u`` (A a 3x3 matrix with last row (0, 0, 1), acting
on pixels) is folded into the cameras as ``K' = A K``. This is exact for the full
distortion model: :meth:`Cameras.project` computes ``uv = K[:2, :2] x_d + K[:2, 2]``
with ``x_d`` the *distorted* normalised coordinates, an affine map of ``x_d``;
composing it with A gives ``uv' = (A_2 K_2) x_d + (A_2 c + a)``, i.e. the intrinsics
``A K``, while the lens model (which acts on ``x_d`` before K) is untouched. For a
rotation, ``A K`` is no longer upper-triangular (``K'[1, 0] != 0``); the back-
projection inverts the full 2x2 block, so triangulation with augmented cameras is
exact too. Image sizes stay the same: the augmented view is rendered on the
original canvas and points that leave it are invisible.

So the decoder never needs the affine itself: augmented views + augmented cameras
give predictions in the same world frame, which the cross-affine consistency loss
compares across slots (slot 0 = identity, as the release).

Sampling (release: ``standard_augmentations.yaml``): per random slot and view,
with probability 0.5 a rotation uniform in +-45 deg; with probability 0.5 a scale
change of +U(0.1, 0.35) (probability 0.5) else -U(0.1, 0.35)/2; about the image
centre. Paper variant (App. B): rotation U(-45, 45) deg and scale 1 + U(-0.35, 0.35),
always applied.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch.nn import functional as F

from dispose.checks import check_choice, check_shape
from dispose.geometry import Cameras

AUGMENT_MODES = ("release", "paper")


@dataclass(frozen=True)
class AugmentConfig:
    """Geometric augmentation; defaults are the release (src/data/transforms/augmentation.py)."""

    mode: str = "release"  # "release" or "paper"
    num_slots: int = 3  # release: A = 3, slot 0 is the identity
    rotation_deg: float = 45.0  # release and paper
    rotation_prob: float = 0.5  # release (paper: always)
    scale_prob: float = 0.5  # release (paper: always)
    scale_up_prob: float = 0.5  # release: up-scaling vs down-scaling
    scale_range: tuple[float, float] = (0.1, 0.35)  # release: +U(0.1, 0.35)
    scale_down_divisor: float = 2.0  # release: down-scaling is -U(0.1, 0.35) / 2
    paper_scale: float = 0.35  # paper: scale 1 + U(-0.35, 0.35)
    max_retries: int = 100  # release: resample until a labelled person stays visible

    def __post_init__(self) -> None:
        check_choice(self.mode, AUGMENT_MODES, "mode", "augmentation mode")


def similarity_about(center: torch.Tensor, angle_rad: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """(3, 3) pixel affine rotating by ``angle_rad`` and scaling by ``scale`` about ``center`` (2,) px."""
    c, s = torch.cos(angle_rad) * scale, torch.sin(angle_rad) * scale
    A = torch.eye(3, dtype=center.dtype)
    A[0, 0], A[0, 1], A[1, 0], A[1, 1] = c, -s, s, c
    A[:2, 2] = center - A[:2, :2] @ center
    return A


def _uniform(lo: float, hi: float, gen: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand((), generator=gen, dtype=torch.float64)


def sample_affine(image_size: torch.Tensor, cfg: AugmentConfig, gen: torch.Generator) -> torch.Tensor:
    """One random (3, 3) pixel affine about the centre of a ``(W, H)`` image."""
    size = image_size.to(torch.float64)
    center = (size - 1) / 2
    angle = torch.zeros((), dtype=torch.float64)
    scale = torch.ones((), dtype=torch.float64)
    max_rot = math.radians(cfg.rotation_deg)
    if cfg.mode == "paper":
        angle = _uniform(-max_rot, max_rot, gen)
        scale = 1 + _uniform(-cfg.paper_scale, cfg.paper_scale, gen)
    else:
        if float(torch.rand((), generator=gen)) < cfg.rotation_prob:
            angle = _uniform(-max_rot, max_rot, gen)
        if float(torch.rand((), generator=gen)) < cfg.scale_prob:
            delta = _uniform(*cfg.scale_range, gen)
            up = float(torch.rand((), generator=gen)) < cfg.scale_up_prob
            scale = 1 + delta if up else 1 - delta / cfg.scale_down_divisor
    return similarity_about(center, angle, scale)


def transform_points(uv: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """Apply per-view affines (V, 3, 3) to pixels (V, *, 2)."""
    V = uv.shape[0]
    flat = uv.reshape(V, -1, 2)
    A = A.to(uv.dtype)
    out = torch.einsum("vij,vpj->vpi", A[:, :2, :2], flat) + A[:, None, :2, 2]
    return out.reshape(uv.shape)


def augment_cameras(cams: Cameras, A: torch.Tensor) -> Cameras:
    """Cameras that see the affinely augmented images: ``K' = A K`` (exact, see module docstring)."""
    check_shape(A, "V 3 3", {"V": cams.num_views}, "A")
    return replace(cams, K=A.to(cams.K) @ cams.K)


def augment_keypoints(keypoints: torch.Tensor, A: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """Transform (V, M, J, 3) ``(u, v, score)`` keypoints; joints that leave the image get score 0."""
    check_shape(keypoints, "V M J 3", {"V": int(A.shape[0])}, "keypoints")
    uv = transform_points(keypoints[..., :2], A)
    size = image_size.to(uv.dtype)[:, None, None, :]
    inside = ((uv >= -0.5) & (uv <= size - 0.5)).all(-1)
    score = torch.where(inside, keypoints[..., 2], torch.zeros_like(keypoints[..., 2]))
    return torch.cat([uv, score[..., None]], dim=-1)


def warp_maps(maps: torch.Tensor, A: torch.Tensor, image_size: torch.Tensor) -> torch.Tensor:
    """Resample (V, C, H_c, W_c) canvases covering (V, 2) images as seen after the pixel affines A.

    Output canvas pixel -> image pixel ``u'`` -> ``A^-1 u'`` -> source canvas (bilinear, zeros outside).
    """
    V, _, H_c, W_c = maps.shape
    dt = maps.dtype
    xs = (torch.arange(W_c, dtype=torch.float64) + 0.5) / W_c  # normalised [0, 1]
    ys = (torch.arange(H_c, dtype=torch.float64) + 0.5) / H_c
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    size = image_size.to(torch.float64)[:, None, None, :]  # (V, 1, 1, 2)
    u_out = torch.stack([gx, gy], -1)[None] * size - 0.5  # (V, H_c, W_c, 2) image px
    u_src = transform_points(u_out, torch.linalg.inv(A.to(torch.float64)))
    grid = 2 * (u_src + 0.5) / size - 1
    return F.grid_sample(maps, grid.to(dt), mode="bilinear", padding_mode="zeros", align_corners=False)


def sample_slot_affines(image_size: torch.Tensor, cfg: AugmentConfig, gen: torch.Generator,
                        keypoints: torch.Tensor | None = None) -> torch.Tensor:
    """(A, V, 3, 3) affines for ``cfg.num_slots`` slots of V views; slot 0 is the identity.

    Args:
        image_size: (V, 2) ``(W, H)``.
        cfg: sampling settings.
        gen: random generator (seed it for reproducibility).
        keypoints: optional (V, M, J, 3) labelled 2D persons; a slot's view is resampled
            (up to ``max_retries`` times, then left unaugmented) until at least one person that
            had a visible joint keeps one inside the image.
    """
    V = int(image_size.shape[0])
    out = torch.eye(3, dtype=torch.float64).expand(cfg.num_slots, V, 3, 3).clone()
    for a in range(1, cfg.num_slots):
        for v in range(V):
            for _ in range(cfg.max_retries):
                A = sample_affine(image_size[v], cfg, gen)
                if keypoints is None or _keeps_a_person(keypoints[v:v + 1], A[None], image_size[v:v + 1]):
                    out[a, v] = A
                    break
    return out


def _keeps_a_person(keypoints: torch.Tensor, A: torch.Tensor, image_size: torch.Tensor) -> bool:
    labelled = (keypoints[..., 2] > 0).any(-1)  # (1, M)
    if not bool(labelled.any()):
        return True
    kept = (augment_keypoints(keypoints, A, image_size)[..., 2] > 0).any(-1)
    return bool((kept & labelled).any())
