"""Distance of Shelf actor 2's ground-truth left wrist to the nearest RAW BODY25 wrist candidate.

Usage: ``python docs/scripts/shelf_wrist_candidates.py [FIRST LAST]`` (default test frames 576..593).
For every frame where actor 2 is annotated, the GT left wrist (SHELF14) is projected into each
camera and compared with every unassigned OpenPose candidate of BODY25 type ``l_wrist`` and
``r_wrist`` (before PAF grouping, so no grouping choice can hide a closer candidate). Prints,
per view, the pixel distance to the nearest candidate of each type, then the number of frames
in which at most one view has any wrist candidate within ``NEAR_PX``: there, no detection-based
method can triangulate a wrist near the annotation.
"""
import sys

import numpy as np
import torch

from dispose.data.paths import default_data_root
from dispose.data.shelf import load_shelf_campus
from dispose.data.skeletons import BODY25, SHELF14

ACTOR = 1  # 0-based GT actor index: "actor 2" of the PCP tables
NEAR_PX = 40.0  # a wrist candidate this close would put the lower arm within PCP's tolerance in most views

first, last = (int(sys.argv[1]), int(sys.argv[2])) if len(sys.argv) > 2 else (576, 593)
frames = load_shelf_campus(default_data_root() / "shelf", "shelf", frames=range(first, last + 1))
types = {"L": BODY25.index("l_wrist"), "R": BODY25.index("r_wrist")}
hopeless = seen = 0
for frame in frames:
    ids = list(frame.gt.ids)
    if ACTOR not in ids:
        continue
    seen += 1
    wrist = torch.as_tensor(frame.gt.poses[ids.index(ACTOR), SHELF14.index("l_wrist")])
    uv = frame.cameras.project(wrist[None])[0][:, 0].numpy()  # (V, 2) px
    cells, near_views = [], 0
    for v, view in enumerate(frame.views):
        dists = {}
        for name, j in types.items():
            cand = np.asarray(view.candidates[j]).reshape(-1, 3)
            dists[name] = float(np.linalg.norm(cand[:, :2] - uv[v], axis=1).min()) if len(cand) else np.inf
        near_views += min(dists.values()) <= NEAR_PX
        cells.append(f"v{v} L{dists['L']:5.0f} R{dists['R']:5.0f}")
    hopeless += near_views <= 1
    print(frame.index, " | ".join(cells))
print(f"{hopeless} of {seen} frames have a wrist candidate within {NEAR_PX:.0f} px of the GT left wrist "
      f"in at most one view")
