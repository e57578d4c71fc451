"""What a calibration without its lens distortion does (every camera's coefficients set to 0), and whether the
reprojection residuals show it (docs/results.md, "A distortion left out of every camera").

Panoptic's HD cameras have k1 ~ -0.24..-0.29; their simulated detections are drawn through the true
distortion, then the method runs on the calibration with and without it. Per camera, the residuals
(detection - reprojection, px) of the used detections' confident joints are fitted by the radial
term of a missing k1, ``k * r^2 * (f_x x_n, f_y y_n)``; printed: k, the share of the residual energy it
explains, the median residual (px), for Panoptic, Panoptic without distortion, and Shelf's real
detections and calibration (which stores no distortion) as a reference.

    python docs/scripts/missing_distortion.py [METHOD]   (default mvpose; ~1 min)
"""
from __future__ import annotations

import dataclasses
import sys
import warnings

import numpy as np
import torch

from dispose.cli.datasets import load_dataset_frames
from dispose.geometry import Cameras
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import MISFIT_MIN_JOINTS, MISFIT_MIN_SCORE, run_spec, score_panoptic15

warnings.filterwarnings("ignore")


def radial_fits(frames, preds) -> list[str]:
    """Per camera 'k / explained share / median px' of the missing-k1 fit of the residuals."""
    V = frames[0].num_views
    res, basis = [[] for _ in range(V)], [[] for _ in range(V)]
    for f, p in zip(frames, preds):
        if not p.poses.shape[0]:
            continue
        uv, depth = (x.numpy() for x in f.cameras.project(torch.as_tensor(p.poses, dtype=f.cameras.dtype)))
        K = f.cameras.K.numpy()
        for i, v in zip(*np.nonzero(p.edges >= 0)):
            d = np.asarray(f.views[v].poses)[p.edges[i, v]]
            ok = (d[:, 2] >= MISFIT_MIN_SCORE) & p.valid[i] & (depth[v, i] > 0)
            if ok.sum() < MISFIT_MIN_JOINTS:
                continue
            q = uv[v, i][ok]
            xn, yn = (q[:, 0] - K[v, 0, 2]) / K[v, 0, 0], (q[:, 1] - K[v, 1, 2]) / K[v, 1, 1]
            r2 = xn ** 2 + yn ** 2
            res[v].append(d[ok, :2] - q)
            basis[v].append(np.stack([r2 * xn * K[v, 0, 0], r2 * yn * K[v, 1, 1]], -1))
    cells = []
    for r, b in zip(res, basis):
        r, b = np.concatenate(r), np.concatenate(b)
        k = (r * b).sum() / (b * b).sum()
        explained = 1 - ((r - k * b) ** 2).sum() / (r ** 2).sum()
        cells.append(f"{k:+.3f} / {explained:.2f} / {np.median(np.linalg.norm(r, axis=-1)):.1f}")
    return cells


def without_distortion(f):
    c = f.cameras
    return dataclasses.replace(f, cameras=Cameras.create(c.K, c.R, c.t, torch.zeros_like(c.dist),
                                                         image_size=c.image_size, names=c.names))


method = sys.argv[1] if len(sys.argv) > 1 else "mvpose"
panoptic, _ = load_dataset_frames("panoptic", None, None, 0)
shelf, _ = load_dataset_frames("shelf", None, None, None)
for name, frames in (("panoptic", panoptic), ("panoptic, distortion left out", [without_distortion(f) for f in panoptic]),
                     ("shelf (real)", shelf)):
    preds, _ = run_spec(MethodSpec(method, PipelineConfig()), frames, progress=False)
    found = sum(p.poses.shape[0] for p in preds)
    extra = ""
    if frames[0].gt.joint_set == "panoptic15":
        s = score_panoptic15(frames, preds)
        extra = f", MPJPE {s.pose.mpjpe:.1f} mm, Recall@500 {100 * s.pose.recall500:.1f}"
    print(f"| {name} | {found} people{extra} | " + " | ".join(radial_fits(frames, preds)) + " |")
