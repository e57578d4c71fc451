"""Score methods on synthetic rigs of two, three and four cameras (the left-over matching's view rule).

Usage: ``python docs/scripts/small_rigs.py METHODS SETS`` (e.g. ``compose,mvpose,dispose-stage1,dispose
3cam,3cam_crowd,2cam``; a few minutes per set on 2 cores, 1 torch thread). Sets (100 frames each):
``3cam`` = ``two_view_people.py``'s 3-camera frames (2-4 people, seed 13); ``3cam_crowd`` = 4-6 people
>= 350 mm apart on 2.5 x 2.5 m seen by 3 cameras (seed 78); ``2cam`` (2-4 people, seed 12); ``4cam``
(2-4 people, seed 14). Prints one markdown row per set and method: mAP, Recall@500, MPJPE and the people
counts (predicted, ghosts, missed; by root distance, 500 mm).
"""
import sys
import warnings

import torch

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py

SETS = {"3cam": dict(num_people=(2, 4), num_views=3, seed=13),
        "3cam_crowd": dict(num_people=(4, 6), num_views=3, area_mm=(2500.0, 2500.0), min_root_distance_mm=350.0,
                           seed=78),
        "2cam": dict(num_people=(2, 4), num_views=2, seed=12),
        "4cam": dict(num_people=(2, 4), num_views=4, seed=14)}

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
methods, sets = sys.argv[1].split(","), sys.argv[2].split(",")
for name in sets:
    frames = generate_frames(SceneConfig(**SETS[name]), 100)
    for method in methods:
        preds, _ = run_method(make_method(method, PipelineConfig()), frames, progress=False)
        print(f"| {name} | {method} | {score_text('synthetic', frames, preds)} | {counts_text(frames, preds)} |",
              flush=True)
