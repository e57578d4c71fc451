"""Test helper: write synthetic Panoptic-15 detections as a COCO-17 keypoint-results folder."""
from __future__ import annotations

import numpy as np

# Panoptic-15 index of each COCO-17 joint (None: not in Panoptic-15 -> written with score 0).
P15_OF_COCO = (1, None, None, None, None, 3, 9, 4, 10, 5, 11, 6, 12, 7, 13, 8, 14)


def p15_to_coco(p15: np.ndarray) -> np.ndarray:
    """(*, 15, 3) Panoptic-15 -> (*, 17, 3) COCO-17 with the face joints missing."""
    out = np.zeros(p15.shape[:-2] + (17, 3))
    for c, p in enumerate(P15_OF_COCO):
        if p is not None:
            out[..., c, :] = p15[..., p, :]
    return out
