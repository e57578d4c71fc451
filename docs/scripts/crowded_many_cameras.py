"""Crowds on rigs of more than 8 cameras where nobody is seen by more than SEEN of them: does
``HypergraphConfig.max_exact_clique`` (whose greedy set comes from the root pre-filter and can mix
people) fire, and what does it cost?

Usage: ``python docs/scripts/crowded_many_cameras.py V SEEN`` (e.g. ``12 8``, ``10 6``; ~1 min each on
2 cores). Synthetic frames (20, 5-6 people on 3 x 3 m at least 50 cm apart, seed 41) whose every person's
detections are removed from V - SEEN random cameras (seed 0); `dispose-stage1` with the shipped
checkpoint, ``max_exact_clique`` 0 (every sub-edge) and 8 (shipped), one torch thread. Prints per setting:
frames grown dominantly, hyperedges per frame, scores, people counts, ms per frame.
"""
import dataclasses
import sys
import time
import warnings
from dataclasses import replace

import numpy as np
import torch

from dispose.assignment.inputs import prepare_frames
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
V, seen = int(sys.argv[1]), int(sys.argv[2])
scene = SceneConfig(num_people=(5, 6), num_views=V, area_mm=(3000.0, 3000.0), min_root_distance_mm=500.0, seed=41)
rng = np.random.default_rng(0)
frames = []
for f in generate_frames(scene, 20):
    hidden = {p: set(rng.choice(V, V - seen, replace=False).tolist()) for p in range(f.gt.num_people)}
    views = tuple(det.take(np.nonzero([not (pid >= 0 and v in hidden[int(pid)]) for pid in det.person_ids])[0])
                  for v, det in enumerate(f.views))
    frames.append(dataclasses.replace(f, views=views))
print("| cameras | seen by | max_exact_clique | frames grown dominantly | hyperedges/frame | score | people | ms/frame |")
print("|---|---|---|---|---|---|---|---|")
for clique in (0, 8):
    m = make_method("dispose-stage1", PipelineConfig())
    m.model.cfg = replace(m.model.cfg, hypergraph=replace(m.model.cfg.hypergraph, max_exact_clique=clique))
    graphs = [p.hypergraph for p in prepare_frames(frames, m.model.cfg)]
    start = time.perf_counter()
    preds, _ = run_method(m, frames, progress=False)
    ms = (time.perf_counter() - start) / len(frames) * 1000
    print(f"| {V} | {seen} | {clique} | {sum(g.dominant for g in graphs)} of {len(graphs)} | "
          f"{np.mean([g.num_edges for g in graphs]):.0f} | {score_text('synthetic', frames, preds)} | "
          f"{counts_text(frames, preds)} | {ms:.0f} |", flush=True)
