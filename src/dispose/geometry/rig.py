"""A camera rig as a whole: its span, the point its optical axes meet, the cameras' fields of view, and the
rotation that makes its world z up. Conventions as in :mod:`dispose.geometry` (world mm, ``x_cam = R X + t``,
OpenCV axes: row 0 of ``R`` is the image's x axis in the world, row 1 its y (down), row 2 the optical axis)."""
from __future__ import annotations

import torch

from dispose.geometry.cameras import Cameras, mean_image_up

# ours: the optical axes of cameras all within this angle of one line (parallel or opposite: cameras facing
# each other) meet nowhere in particular
PARALLEL_AXES_DEG = 5.0
# ours: below this share of the cameras' x-axis spread (second eigenvalue of sum x x^T over V), the x axes are
# near-parallel (cameras facing one way) and do not fix the up direction
PARALLEL_X_AXES_SHARE = 0.05


class LevelingError(ValueError):
    """The rig's up direction cannot be told from the cameras' orientations."""


def camera_span_mm(R: torch.Tensor, t: torch.Tensor) -> float:
    """The largest distance between two camera centres ``C = -R^T t`` of (V, 3, 3) ``R``, (V, 3) ``t``, in the unit
    of ``t`` (mm for :class:`Cameras`; a calibration file's own unit before conversion); 0 for one camera. (Not
    :func:`~dispose.geometry.cameras.camera_spread_mm`, the largest distance from the centres' mean.)"""
    centres = -torch.einsum("vji,vj->vi", R.double(), t.double())
    return float((centres[:, None] - centres[None]).norm(dim=-1).max())


def optical_axes(R: torch.Tensor) -> torch.Tensor:
    """(V, 3) unit viewing directions of (V, 3, 3) world-to-camera rotations in the world (row 2 of ``R``)."""
    return R[:, 2, :]


def common_point(cams: Cameras) -> torch.Tensor | None:
    """(3,) float64 mm: the world point nearest (least squares) to every camera's optical axis; None when there
    is one camera or every axis lies within :data:`PARALLEL_AXES_DEG` of one line (parallel, or cameras
    facing each other: no single nearest point)."""
    if cams.num_views < 2:
        return None
    d = optical_axes(cams.R).double()
    cos = (d @ d.T).abs().clamp(max=1.0)
    if float(torch.rad2deg(torch.arccos(cos)).max()) < PARALLEL_AXES_DEG:
        return None
    A = torch.eye(3, dtype=d.dtype) - d[:, :, None] * d[:, None, :]  # (V, 3, 3) projectors off each axis
    c = cams.centers().double()
    return torch.linalg.solve(A.sum(0), (A @ c[:, :, None]).sum(0))[:, 0]


def horizontal_fov_deg(cams: Cameras) -> torch.Tensor:
    """(V,) the pinhole horizontal field of view in degrees, 2 atan(W / 2 fx) (distortion left out)."""
    return torch.rad2deg(2 * torch.atan(cams.image_size[:, 0] / (2 * cams.K[:, 0, 0])))


def level_rotation(R: torch.Tensor) -> torch.Tensor:
    """(3, 3) float64 rotation ``Q`` of the world (``X_new = Q X``) that makes ``+z`` the rig's up direction.

    Up is the direction most perpendicular to every camera's x axis (row 0 of ``R``, which is horizontal for a
    camera mounted upright, without roll), signed to agree with the mean image-up (:func:`mean_image_up`).
    Cameras whose x axes are near-parallel (:data:`PARALLEL_X_AXES_SHARE`: all facing one way) leave the up
    direction's tilt about that axis unknown (a wall of cameras pitched down looks the same as a level one in
    a tilted world): :class:`LevelingError`. Apply ``Q`` with :meth:`Cameras.with_world_rotation`.
    """
    R = R.double()
    x = R[:, 0, :]  # (V, 3) image-right directions in the world
    evals, evecs = torch.linalg.eigh(x.T @ x)  # ascending
    if float(evals[1]) < PARALLEL_X_AXES_SHARE * R.shape[0]:
        raise LevelingError("the cameras' image x axes are near-parallel (the cameras face one way), so their "
                            "orientations do not tell how the world is tilted about that axis")
    up = evecs[:, 0]
    up = up if float(up @ mean_image_up(R)) >= 0 else -up
    z = up.new_tensor([0.0, 0.0, 1.0])
    axis = torch.linalg.cross(up, z)
    sin, cos = float(axis.norm()), float(up @ z)
    if sin < 1e-12:  # already up, or upside down: half a turn about x
        return torch.eye(3, dtype=up.dtype) if cos > 0 else torch.diag(up.new_tensor([1.0, -1.0, -1.0]))
    k = axis / sin
    zero = k.new_zeros(())
    Kx = torch.stack([torch.stack([zero, -k[2], k[1]]), torch.stack([k[2], zero, -k[0]]),
                      torch.stack([-k[1], k[0], zero])])
    return torch.eye(3, dtype=up.dtype) + sin * Kx + (1 - cos) * (Kx @ Kx)  # Rodrigues: turns up onto +z
