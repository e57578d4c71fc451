"""Crowds on the real 31-camera CMU Panoptic HD dome: synthetic people seen through the real calibration.

Usage: ``python docs/scripts/dome_crowd.py PEOPLE FRAMES METHOD[,METHOD...]`` (e.g. ``20 5 dispose,mvpose``;
several minutes per method on 2 cores: ~8-16 s per frame at 20 people). The calibration is
``$DISPOSE_DATA/panoptic/160906_band1/calibration_160906_band1.json`` (all 31 HD cameras); the frames are
independent synthetic scenes (``SceneConfig(num_people=(K, K), rig="real", seed=3)``, the default
detection noise model). Prints per method: the people counts (predicted, ghosts, missed, by root distance),
pose mAP / Recall@500 / MPJPE and ms per frame, as a markdown table row.
"""
import sys
import time
import warnings

import torch

from dispose.data.calibration import read_panoptic_calibration
from dispose.data.paths import default_data_root
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py

CALIBRATION = "panoptic/160906_band1/calibration_160906_band1.json"

torch.set_num_threads(1)
people, num_frames, methods = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(",")
with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # the z-up check on Panoptic's raw calibration axes
    cams = read_panoptic_calibration(default_data_root() / CALIBRATION)
frames = generate_frames(SceneConfig(num_people=(people, people), rig="real", seed=3), num_frames, cameras=cams)
print("| method | cameras | people per frame | frames | people found | score | ms/frame |")
print("|---|---|---|---|---|---|---|")
for name in methods:
    method = make_method(name, PipelineConfig())
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        preds, _ = run_method(method, frames, progress=False)
    ms = (time.perf_counter() - start) / len(frames) * 1000
    print(f"| {name} | {cams.num_views} | {people} | {len(frames)} | {counts_text(frames, preds)} | "
          f"{score_text('synthetic', frames, preds)} | {ms:.0f} |", flush=True)
    for w in {str(w.message)[:160] for w in said}:
        print(f"  warned: {w}", file=sys.stderr)
