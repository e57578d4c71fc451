"""Pseudo-labels (``label_frame``) with ``merge_split_mm`` 0 vs 150: compose and mvpose.

Usage: ``python docs/scripts/split_people_labels.py`` (~3 min on 2 cores). Synthetic frames: random
rigs of 3-8 cameras (40 frames each, 1-5 people, seeds 503-508) and 60 lone-person frames (5 cameras,
seed 31). Prints per solver and set the frames whose correspondences differ and the accepted people.
"""
import warnings
from dataclasses import replace
import numpy as np
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.solvers.pseudo_labels import PseudoLabelConfig, label_frame
from dispose.solvers.registry import make_solver
warnings.simplefilter("ignore")
cfg = PseudoLabelConfig(); off = replace(cfg, triangulation=replace(cfg.triangulation, merge_split_mm=0.0))
sets = {f"random rig {V} views": generate_frames(SceneConfig(num_people=(1, 5), num_views=V, seed=500 + V), 40) for V in range(3, 9)}
sets["lone person 5 views"] = generate_frames(SceneConfig(num_people=(1, 1), num_views=5, seed=31), 60)
for solver in ("compose", "mvpose"):
    solve = make_solver(solver)
    for name, frames in sets.items():
        diff = people_on = people_off = 0
        for f in frames:
            a, b = label_frame(f, solve, cfg), label_frame(f, solve, off)
            people_on += int(a.person_valid.sum()); people_off += int(b.person_valid.sum())
            if a.correspondences.shape != b.correspondences.shape or not np.array_equal(a.correspondences, b.correspondences):
                diff += 1
        print(solver, name, f"frames whose labels differ {diff}/{len(frames)}, accepted people {people_off} -> {people_on}", flush=True)
