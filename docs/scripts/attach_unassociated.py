"""Measure the pipeline's attachment of left-over detections (PipelineConfig.attach_unassociated), off vs on.

Usage: ``python docs/scripts/attach_unassociated.py [METHODS]`` (default
``compose,mvpose,dispose-stage1,dispose``; ~10 min on 2 cores). Data: Shelf test frames (real BODY25
detections, PCP), ``dispose eval panoptic --simulate-detections 0`` frames and ``dispose eval synthetic``
frames (mAP, Recall@500, MPJPE). Prints one row per dataset, method and setting (docs/results.md),
then, for Shelf and compose, how many detections have no root, how many confident joints they have
and how many the step attaches.
"""
import sys
import warnings
from dataclasses import replace

import numpy as np
import torch

from dispose.assignment.candidates import HIPS, SHOULDERS, detection_roots
from dispose.cli.datasets import load_dataset_frames
from dispose.data.skeletons import PANOPTIC15
from dispose.pipeline.methods import PipelineConfig, make_method, make_solver
from dispose.pipeline.run import run_method
from dispose.solvers.pose_triangulation import attach_unassociated_detections

from score_text import score_text  # docs/scripts/score_text.py

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
methods = (sys.argv[1] if len(sys.argv) > 1 else "compose,mvpose,dispose-stage1,dispose").split(",")
print("| data | method | attach | score |\n|---|---|---|---|")
for dataset, seed in (("shelf", None), ("panoptic", 0), ("synthetic", 0)):
    frames, _ = load_dataset_frames(dataset, None, None, seed)
    for name in methods:
        for attach in (False, True):
            method = make_method(name, replace(PipelineConfig(), attach_unassociated=attach))
            preds, _ = run_method(method, frames, progress=False)
            score = score_text(dataset, frames, preds)
            print(f"| {dataset} ({len(frames)} frames) | {name} | {'on' if attach else 'off'} | {score} |", flush=True)

frames, _ = load_dataset_frames("shelf", None, None, None)
cfg = PipelineConfig()
solve = make_solver("compose", cfg)
joints, attached = [], 0
for f in frames:
    for v in f.views:
        poses = np.asarray(v.poses)
        rootless = detection_roots(poses, PANOPTIC15.root, HIPS, SHOULDERS)[:, 2] <= 0
        joints += list((poses[rootless, :, 2] >= cfg.triangulation.confidence_threshold).sum(-1))
    assoc = solve(f.cameras, f.views)
    after = attach_unassociated_detections(f.cameras, f.views, assoc, cfg.triangulation)
    attached += int((after.edges >= 0).sum() - (assoc.edges >= 0).sum())
print(f"Shelf: {len(joints)} detections without a root; confident joints (score >= 0.3) per such detection: "
      f"{dict(enumerate(np.bincount(joints).tolist()))}; compose + attachment: {attached} detections attached")
