"""Single-view completion of joints that could not be triangulated.

A joint seen (score >= ``min_score``) in only one view of a person cannot be
triangulated, but it lies on that view's ray. When its parent joint in the
Panoptic-15 tree (:data:`~dispose.solvers.anatomy.PANOPTIC15_BONES`: neck -> nose,
shoulders, mid-hip; shoulder -> elbow -> wrist; mid-hip -> hip -> knee -> ankle) is known,
the joint is placed on the ray at the bone's mean length from the parent: of the (up to)
two such points the one nearer to a ``guess`` (e.g. the mean-pose imputation) is taken;
when the ray passes farther than the bone length from the parent, the ray's closest point
to the parent. Joints are visited parents first, so a completed elbow anchors its wrist.

This is evidence-based filling *for the metrics*: completed joints are not triangulated
and the prediction file still writes them ``null``.

Legend: V views, P people, J = 15 joints. World mm, image px.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dispose.geometry import Cameras
from dispose.solvers.anatomy import PANOPTIC15_BONES


@dataclass(frozen=True)
class CompletionConfig:
    """Parameters of :func:`complete_single_view_joints`."""

    enabled: bool = True  # ours
    min_score: float = 0.3  # release: a 2D joint counts from score 0.3 (as triangulation)


def complete_single_view_joints(cams: Cameras, det: np.ndarray, poses: np.ndarray, known: np.ndarray,
                                guess: np.ndarray, cfg: CompletionConfig = CompletionConfig(),
                                eligible: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Place unknown joints seen in one view on that view's ray, at bone length from their parent.

    Args:
        cams: V cameras.
        det: (V, P, 15, 3) each person's 2D detection per view ``(x_px, y_px, score)``, zeros where absent.
        poses: (P, 15, 3) mm; entries where ``known`` are kept.
        known: (P, 15) bool, the triangulated joints.
        guess: (P, 15, 3) mm, a rough position of every joint (picks between the two ray points).
        cfg: parameters.
        eligible: optional (P, 15) bool, the unknown joints that may be completed (default: all unknown).

    Returns:
        poses (P, 15, 3) with completed joints filled, and completed (P, 15) bool.
    """
    poses = np.array(poses, dtype=np.float64)
    completed = np.zeros(known.shape, dtype=bool)
    if not cfg.enabled or poses.shape[0] == 0:
        return poses, completed
    have = known.copy()
    may = ~known if eligible is None else (eligible & ~known)
    score = det[..., 2]
    centers = cams.centers().detach().cpu().double().numpy()  # (V, 3)
    rays = cams.pixels_to_rays(torch.as_tensor(det[..., :2], dtype=cams.dtype)).cpu().double().numpy()
    for bone in PANOPTIC15_BONES:  # parents come first (the table is a tree walk from the neck)
        parent, child = bone.a, bone.b
        seen = score[:, :, child] >= cfg.min_score  # (V, P)
        todo = may[:, child] & ~have[:, child] & have[:, parent] & seen.any(0)
        for p in np.nonzero(todo)[0]:
            v = int(np.argmax(np.where(seen[:, p], score[:, p, child], -1.0)))
            c, d = centers[v], rays[v, p, child]
            anchor = poses[p, parent]
            t0 = float((anchor - c) @ d)  # ray parameter of the point closest to the parent
            foot = c + t0 * d
            off = float(np.linalg.norm(anchor - foot))
            if off >= bone.mean_mm:
                point = foot
            else:
                h = float(np.sqrt(bone.mean_mm ** 2 - off ** 2))
                near, far = c + (t0 - h) * d, c + (t0 + h) * d
                point = near if np.linalg.norm(near - guess[p, child]) <= np.linalg.norm(far - guess[p, child]) else far
            poses[p, child] = point
            have[p, child] = True
            completed[p, child] = True
    return poses, completed
