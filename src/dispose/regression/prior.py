"""The Stage II initial pose: a yaw-averaged mean pose placed at each root.

The release's "T-pose" prior (``checkpoints/t_pose.pt``) is in fact a mean pose
averaged over rotations about the vertical axis: every joint's horizontal offset
averages out, leaving a vertical stick of root-relative heights. It has no
parameters. :data:`MEAN_POSE_P15_MM` records its values (release facts, Sec. 6.1);
:func:`yaw_averaged_mean_pose` shows how such a prior is computed from a bank of
poses.

Conventions: Panoptic-15 joint order (:data:`dispose.data.skeletons.PANOPTIC15`),
root = ``mid_hip``; world millimetres, z up.

>>> import torch
>>> poses = place_prior(torch.tensor([[1000.0, 0.0, 900.0]]))
>>> tuple(poses.shape), float(poses[0, 1, 2])  # the nose is 653 mm above the root
((1, 15, 3), 1553.0)
"""
from __future__ import annotations

import math

import torch

from dispose.checks import check_shape
from dispose.data.skeletons import PANOPTIC15

# Root-relative offsets (x, y, z) in mm, Panoptic-15 order; release: checkpoints/t_pose.pt
# (heights as recorded; horizontal offsets are the release's small residuals, shoulders only).
MEAN_POSE_P15_MM: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, 493.0),    # neck
    (0.0, 0.0, 653.0),    # nose
    (0.0, 0.0, 0.0),      # mid_hip (root)
    (24.0, 0.0, 493.0),   # l_shoulder
    (0.0, 0.0, 255.0),    # l_elbow
    (0.0, 0.0, 186.0),    # l_wrist
    (0.0, 0.0, 3.0),      # l_hip
    (0.0, 0.0, -318.0),   # l_knee
    (0.0, 0.0, -668.0),   # l_ankle
    (-20.0, 0.0, 493.0),  # r_shoulder
    (0.0, 0.0, 270.0),    # r_elbow
    (0.0, 0.0, 201.0),    # r_wrist
    (0.0, 0.0, 3.0),      # r_hip
    (0.0, 0.0, -313.0),   # r_knee
    (0.0, 0.0, -657.0),   # r_ankle
)

# Evenly spaced yaw angles used by default to average a pose bank (any count >= 2
# cancels the horizontal components exactly).
DEFAULT_NUM_YAWS = 8


def mean_pose_tensor(dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """(15, 3) :data:`MEAN_POSE_P15_MM` as a tensor (mm)."""
    return torch.tensor(MEAN_POSE_P15_MM, dtype=dtype, device=device)


def place_prior(roots: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
    """Initial 3D poses: the prior's root-relative offsets added to each root.

    Args:
        roots: (P, 3) root (mid-hip) positions, world mm.
        prior: (J, 3) root-relative offsets, mm; default :data:`MEAN_POSE_P15_MM`.

    Returns:
        (P, J, 3) world mm.
    """
    check_shape(roots, "P 3", name="roots")
    if prior is None:
        prior = mean_pose_tensor(roots.dtype, roots.device)
    check_shape(prior, "J 3", name="prior")
    return roots[:, None, :] + prior.to(roots)[None]


def _yaw_matrices(angles: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angles), torch.sin(angles)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(*angles.shape, 3, 3)


def yaw_averaged_mean_pose(poses: torch.Tensor, visible: torch.Tensor | None = None,
                           root_index: int = PANOPTIC15.root, yaws: torch.Tensor | None = None) -> torch.Tensor:
    """Mean root-relative pose of a bank, averaged over rotations about the vertical (z) axis.

    Each pose is made root-relative, rotated by every angle in ``yaws`` and averaged
    per joint over the bank (only where the joint is visible). With evenly spaced
    angles the horizontal components cancel and the result is a vertical stick of
    mean heights; random angles leave small horizontal residuals, as in the release.

    Args:
        poses: (B, J, 3) world mm, z up.
        visible: (B, J) bool; default all visible. Poses whose root is invisible are ignored.
        root_index: index of the root joint.
        yaws: (K,) angles in radians; default ``DEFAULT_NUM_YAWS`` evenly spaced angles.

    Returns:
        (J, 3) root-relative offsets in mm (zeros for joints never visible).
    """
    check_shape(poses, "B J 3", name="poses")
    B, J, _ = poses.shape
    if visible is None:
        visible = torch.ones(B, J, dtype=torch.bool, device=poses.device)
    if yaws is None:
        yaws = torch.arange(DEFAULT_NUM_YAWS, dtype=poses.dtype, device=poses.device) * (
            2 * math.pi / DEFAULT_NUM_YAWS)
    visible = visible & visible[:, root_index, None]
    rel = poses - poses[:, root_index, None, :]  # (B, J, 3)
    rot = _yaw_matrices(yaws.to(poses))  # (K, 3, 3)
    rotated = torch.einsum("kij,bnj->kbni", rot, rel).mean(0)  # (B, J, 3)
    w = visible.to(poses.dtype)[..., None]
    return (rotated * w).sum(0) / w.sum(0).clamp(min=1)
