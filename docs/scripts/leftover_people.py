"""Measure the pipeline's left-over association (PipelineConfig.associate_leftovers), off vs on.

Usage: ``python docs/scripts/leftover_people.py [METHODS [SETS]]`` (default methods
``compose,dispose-stage1,dispose``; sets ``hidden,standard``; ~20 min on 2 cores). ``mvpose`` is not
affected (its own association is not re-run).

``hidden``: synthetic 5-camera frames (60, 2-4 people, seed 21) where half the people (drawn per frame,
seed 0) have their lower body (mid-hip, hips, knees, ankles) hidden, as behind a desk or an operating
table, in all cameras but ``keep`` of them (keep = 1 and 0; keep = 5: nothing hidden). The hidden joints
cannot be triangulated, so besides the usual scores (all 15 joints) it scores the upper body (neck, nose,
shoulders, elbows, wrists): a true person is found when some prediction's mean upper-body joint error is
below 100 mm (each prediction matched once, nearest first); ghosts = predictions within 500 mm of no
true person's upper body; MPJPE over the upper body of the found people.
``standard``: the sets of docs/scripts/two_view_people.py (Shelf PCP; Panoptic, synthetic, crowd,
onlookers, 3 cameras: mAP, Recall@500, MPJPE and people counts).
"""
import dataclasses
import sys
import time
import warnings

import numpy as np
import torch

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
LOWER = [2, 6, 7, 8, 12, 13, 14]  # Panoptic-15 mid-hip, hips, knees, ankles
UPPER = [0, 1, 3, 4, 5, 9, 10, 11]  # neck, nose, shoulders, elbows, wrists
FOUND_MM = 100.0
GHOST_MM = 500.0


def hide_lower_body(frames, share: float, keep: int, seed: int = 0):
    """``frames`` where each person, with probability ``share``, has its lower body hidden in all cameras
    but ``keep`` random ones (the detection's joints get score 0)."""
    rng = np.random.default_rng(seed)
    out = []
    for f in frames:
        V = f.num_views
        hidden = {pid: set(rng.choice(V, size=V - keep, replace=False).tolist())
                  for pid in range(f.gt.num_people) if rng.random() < share}
        views = []
        for v, det in enumerate(f.views):
            poses = np.array(det.poses, copy=True)
            rows = [i for i, pid in enumerate(det.person_ids) if v in hidden.get(int(pid), ())]
            poses[np.ix_(rows, LOWER)] = 0.0
            views.append(dataclasses.replace(det, poses=poses))
        out.append(dataclasses.replace(f, views=tuple(views)))
    return out


def upper_body_text(frames, preds) -> str:
    found = ghosts = 0
    errors = []
    for f, p in zip(frames, preds):
        gt = f.gt.poses[:, UPPER]  # (G, 8, 3)
        if not p.poses.shape[0]:
            continue
        d = np.linalg.norm(p.poses[:, None, UPPER] - gt[None], axis=-1).mean(-1)  # (P, G) mm
        ghosts += int((d.min(1) > GHOST_MM).sum())
        d = d.copy()
        while np.isfinite(d).any() and d.min() < FOUND_MM:
            i, j = np.unravel_index(np.argmin(d), d.shape)
            errors.append(d[i, j])
            found += 1
            d[i, :], d[:, j] = np.inf, np.inf
    true = sum(f.gt.num_people for f in frames)
    mpjpe = f"{np.mean(errors):.1f}" if errors else "-"
    return f"upper body: {found} of {true} found, {ghosts} ghosts, MPJPE {mpjpe} mm"


def hidden_sets():
    base = generate_frames(SceneConfig(num_people=(2, 4), num_views=5, seed=21), 60)
    for keep in (5, 1, 0):
        yield (f"lower body of half the people visible in {keep} of 5 cameras", "hidden",
               base if keep == 5 else hide_lower_body(base, 0.5, keep))


def standard_sets():
    from two_view_people import datasets  # docs/scripts/two_view_people.py (its table runs only as a script)
    yield from datasets()


methods = (sys.argv[1] if len(sys.argv) > 1 else "compose,dispose-stage1,dispose").split(",")
sets = (sys.argv[2] if len(sys.argv) > 2 else "hidden,standard").split(",")
print("| data | method | associate_leftovers | score | people | ms/frame |\n|---|---|---|---|---|---|")
for group in sets:
    for label, kind, frames in (hidden_sets() if group == "hidden" else standard_sets()):
        for name in methods:
            for on in (False, True):
                start = time.perf_counter()
                preds, _ = run_method(make_method(name, PipelineConfig(associate_leftovers=on)), frames,
                                      progress=False)
                ms = (time.perf_counter() - start) / len(frames) * 1000
                if kind == "hidden":
                    people = f"{counts_text(frames, preds)}; {upper_body_text(frames, preds)}"
                    kind_ = "synthetic"
                else:
                    people = (counts_text(frames, preds) if kind != "shelf"
                              else f"{sum(p.poses.shape[0] for p in preds)} predicted")
                    kind_ = kind
                print(f"| {label} | {name} | {'on' if on else 'off'} | {score_text(kind_, frames, preds)} | "
                      f"{people} | {ms:.0f} |", flush=True)
