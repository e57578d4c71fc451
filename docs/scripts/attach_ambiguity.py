"""Count the left-over detections that the pipeline's attachment step gives to the wrong person.

Usage: ``python docs/scripts/attach_ambiguity.py [RATIOS]`` (default ``0,1.5,2``; ~1 min). Synthetic
5-view frames (150 each, seed 77) of a crowd (4-6 people, roots >= 35 cm apart on 2.5 x 2.5 m) and of
the default spacing (1-4 people, >= 60 cm on 4 x 4 m); COMPOSE associates, then
``attach_unassociated_detections`` runs with each ``attach_ambiguity_ratio``. An attachment is wrong
when the detection's simulator identity differs from the majority identity of the person's other
detections (simulator identities are read for this count only).
"""
import sys
import warnings
from dataclasses import replace

import numpy as np
import torch

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_solver
from dispose.solvers.pose_triangulation import attach_unassociated_detections

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
ratios = [float(r) for r in (sys.argv[1] if len(sys.argv) > 1 else "0,1.5,2").split(",")]
cfg = PipelineConfig()
solve = make_solver("compose", cfg)
print("| scene | attach_ambiguity_ratio | attached | wrong |\n|---|---|---|---|")
for name, scene in (("crowd: 4-6 people, >= 35 cm", SceneConfig(num_people=(4, 6), area_mm=(2500.0, 2500.0),
                                                                min_root_distance_mm=350.0, seed=77)),
                    ("default: 1-4 people, >= 60 cm", SceneConfig(num_people=(1, 4), seed=77))):
    frames = generate_frames(scene, 150)
    counts = {r: [0, 0] for r in ratios}
    for f in frames:
        before = solve(f.cameras, f.views)
        for r in ratios:
            after = attach_unassociated_detections(f.cameras, f.views, before,
                                                   replace(cfg.triangulation, attach_ambiguity_ratio=r))
            for p, v in zip(*np.nonzero(((after.edges >= 0) & (before.edges < 0)).numpy())):
                others = [int(f.views[u].person_ids[before.edges[p, u]]) for u in range(f.num_views)
                          if before.edges[p, u] >= 0]
                counts[r][0] += 1
                counts[r][1] += int(f.views[v].person_ids[after.edges[p, v]] != max(set(others), key=others.count))
    for r, (n, wrong) in counts.items():
        print(f"| {name} | {r:g} | {n} | {wrong} |", flush=True)
