"""Rigs with more cameras than the shipped Stage I saw: every sub-edge vs the dominant growth.

Usage: ``python docs/scripts/many_cameras.py [VIEWS [FRAMES]]`` (default ``8,10,12`` and 12 frames;
~10 min on 2 cores). Synthetic ring/dome scenes (``SceneConfig(num_people=(1, 4), num_views=V, seed=0)``,
the ``dispose demo`` scenes), one torch thread. ``max_exact_clique`` 0 = every pairwise-consistent
sub-edge of every person (the builder before the setting existed), 8 = the shipped setting (people
seen by more than 8 cameras get the dominant sub-edges only; docs/stage1.md). Prints one markdown row
per rig size, method and setting: scores, predicted / true people, ghosts, misses, ms per frame.
"""
import sys
import time
import warnings
from dataclasses import replace

import torch

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method, solver_method
from dispose.pipeline.refine import with_stage2
from dispose.pipeline.run import run_method
from dispose.regression.refiner import make_stage2_refiner
from dispose.solvers.compose import ComposeConfig
from dispose.solvers.registry import make_solver

from score_text import counts_text, score_text  # docs/scripts/score_text.py

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
views = [int(v) for v in (sys.argv[1] if len(sys.argv) > 1 else "8,10,12").split(",")]
num_frames = int(sys.argv[2]) if len(sys.argv) > 2 else 12


def method(name: str, clique: int):
    cfg = PipelineConfig()
    if name == "compose":
        return solver_method(make_solver("compose", compose=ComposeConfig(max_exact_clique=clique)), cfg, name)
    if name == "mvpose":
        return make_method(name, cfg)
    first = make_method("dispose-stage1", cfg)
    model = first.model
    model.cfg = replace(model.cfg, hypergraph=replace(model.cfg.hypergraph, max_exact_clique=clique))
    return first if name == "dispose-stage1" else with_stage2(first, make_stage2_refiner(None), cfg.duplicates)


print("| cameras | method | max_exact_clique | score | people | ms/frame |\n|---|---|---|---|---|---|")
for V in views:
    frames = generate_frames(SceneConfig(num_people=(1, 4), num_views=V, seed=0), num_frames)
    for name in ("mvpose", "compose", "dispose-stage1", "dispose"):
        for clique in ((0,) if name == "mvpose" else (0, 8)):
            m = method(name, clique)
            start = time.perf_counter()
            preds, _ = run_method(m, frames, progress=False)  # as dispose demo / predict: batched
            ms = (time.perf_counter() - start) / len(frames) * 1000
            setting = "-" if name == "mvpose" else str(clique)
            print(f"| {V} | {name} | {setting} | {score_text('synthetic', frames, preds)} | "
                  f"{counts_text(frames, preds)} | {ms:.0f} |", flush=True)
