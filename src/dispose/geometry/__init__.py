"""Layer 0: camera geometry in pure, batched, differentiable torch.

Conventions (stated once for the whole project, see docs/conventions.md):

- World coordinates are millimetres; for every dataset reader the world is z-up.
- Cameras use column vectors and map world to camera: ``x_cam = R_w2c @ X_world + t_w2c``.
  Camera axes follow OpenCV: x right, y down, z forward (depth > 0 in front).
- Pixels: ``(u, v)`` with the origin at the centre of the top-left pixel, as OpenCV.
- Distortion: the OpenCV rational model, coefficients ordered
  ``(k1, k2, p1, p2, k3, k4, k5, k6)``; Panoptic's ``[k1 k2 p1 p2 k3]`` maps onto
  the first five.
- Dimension letters: V views, P points/persons, J joints, N detections per view, E hyperedges.
"""
from dispose.geometry.cameras import Cameras, camera_groups, project_points, same_cameras, world_to_camera
from dispose.geometry.distortion import distort_normalized, undistort_normalized
from dispose.geometry.triangulation import (
    RobustTriangulation,
    TriangulationResult,
    reprojection_error,
    triangulate,
    triangulate_midpoint,
    triangulate_robust,
)

__all__ = [
    "Cameras",
    "camera_groups",
    "same_cameras",
    "project_points",
    "world_to_camera",
    "distort_normalized",
    "undistort_normalized",
    "TriangulationResult",
    "RobustTriangulation",
    "triangulate",
    "triangulate_robust",
    "triangulate_midpoint",
    "reprojection_error",
]
