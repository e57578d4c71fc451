"""Score methods with the pipeline's minimum number of visible joints per predicted person.

Usage: ``python docs/scripts/min_visible_joints.py METHODS KS DATASETS`` (e.g. ``compose,dispose 12,8,6
shelf,panoptic,synthetic``; ~6 min on 2 cores). Shelf = `dispose eval shelf`'s 301 test frames (PCP,
standard / release head), Panoptic = `dispose eval panoptic --simulate-detections 0`'s 41 frames, synthetic =
`dispose eval synthetic`'s 100 (mAP, Recall@500, MPJPE); ``PipelineConfig.anatomy.min_visible_joints`` = each K.
"""
import sys
import warnings
from dataclasses import replace

import torch

from dispose.cli.datasets import load_dataset_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import score_text  # docs/scripts/score_text.py

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
methods, ks, datasets = sys.argv[1].split(","), [int(k) for k in sys.argv[2].split(",")], sys.argv[3].split(",")
print("| data | method | min visible joints | score |\n|---|---|---|---|")
for dataset in datasets:
    frames, _ = load_dataset_frames(dataset, None, None, None if dataset == "shelf" else 0)
    for name in methods:
        for k in ks:
            base = PipelineConfig()
            cfg = replace(base, anatomy=replace(base.anatomy, min_visible_joints=k))
            preds, _ = run_method(make_method(name, cfg), frames, progress=False)
            score = score_text(dataset, frames, preds)
            print(f"| {dataset} | {name} | {k} | {score} |", flush=True)
