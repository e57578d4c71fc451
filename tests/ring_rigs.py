"""The test suite's ring rig: V cameras on a 4 m ring, 1.5 m high, looking at (0, 0, target_z_mm)."""
from __future__ import annotations

import math

import torch

from dispose.geometry import Cameras

RING_RADIUS_MM, RING_HEIGHT_MM = 4000.0, 1500.0


def ring_cams(V: int, focal_px: float = 1000.0, image=(1000, 800), target_z_mm: float = 1000.0,
              phase: float = 0.0) -> Cameras:
    """Evenly spaced cameras (first azimuth ``phase`` rad), float64, no distortion."""
    ang = torch.arange(V, dtype=torch.float64) * (2 * math.pi / V) + phase
    eye = torch.stack([RING_RADIUS_MM * ang.cos(), RING_RADIUS_MM * ang.sin(), torch.full_like(ang, RING_HEIGHT_MM)], -1)
    return Cameras.from_lookat(eye, torch.tensor([[0.0, 0.0, target_z_mm]]).expand(V, 3), focal_px, image)
