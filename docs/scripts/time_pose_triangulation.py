"""Time the pipeline's triangulation step (`poses_from_association`) on Shelf's test frames.

Usage: ``python docs/scripts/time_pose_triangulation.py [METHOD] [FRAMES]`` (default ``dispose-stage1 100``;
~30 s). The method's associations are recorded once, then ``poses_from_association`` (triangulation,
left-over detections, outlier views, anatomy repair, single-view completion) is re-run on them with one
torch thread; prints ms per frame (best of 3 passes).
"""
import sys
import time
import warnings

import torch

import dispose.pipeline.learned as learned
from dispose.bench.shelf import shelf_test_frames
from dispose.pipeline.methods import PipelineConfig, make_method, poses_from_association

warnings.filterwarnings("ignore")
torch.set_num_threads(1)
name = sys.argv[1] if len(sys.argv) > 1 else "dispose-stage1"
frames = shelf_test_frames()[: int(sys.argv[2]) if len(sys.argv) > 2 else 100]
calls = []


def record(*args, **kwargs):
    calls.append((args, kwargs))
    return poses_from_association(*args, **kwargs)


learned.poses_from_association = record  # the learned methods call it through their module
make_method(name, PipelineConfig()).predict_batch(frames)
learned.poses_from_association = poses_from_association
best = float("inf")
for _ in range(3):
    t0 = time.perf_counter()
    for args, kwargs in calls:
        poses_from_association(*args, **kwargs)
    best = min(best, (time.perf_counter() - t0) / len(calls))
print(f"{name}: poses_from_association {1000 * best:.2f} ms/frame over {len(calls)} Shelf frames (1 thread)")
