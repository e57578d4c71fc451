"""One wrong keypoint: how far does it move the 3D joints? (docs/results.md, "One wrong keypoint")

Synthetic 5-camera frames (``SceneConfig(num_people=(3, 4), num_views=5)``); in the corrupted copy each
detection has, with probability SHARE, one random joint moved to a uniform random place in its image (a
detector's joint snapped onto the wrong limb or person). Each method's triangulated joints (``valid``) of
the people matched to a true person (the nearest by mean joint distance, within 500 mm) are scored: their
mean error, and the share of them more than 100 and 300 mm off. Stage II with and without the outlier
screening of its anchors (``PipelineConfig.stage2_outlier_anchor_px``; 0 = every anchor trusted).

    python docs/scripts/keypoint_outliers.py [FRAMES]   (default 40; ~2 min)
"""
from __future__ import annotations

import sys
import warnings
from dataclasses import replace

import numpy as np

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

SHARE = 0.2  # detections with one wrong joint
MATCH_MM = 500.0
RUNS = (("dispose-stage1", {}), ("dispose", {}), ("dispose", {"stage2_outlier_anchor_px": 0.0}),
        ("compose+stage2", {}), ("compose+stage2", {"stage2_outlier_anchor_px": 0.0}))


def corrupted(frames, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for frame in frames:
        views = []
        for v, view in enumerate(frame.views):
            poses = view.poses.copy()
            w, h = frame.cameras.image_size[v].tolist()
            for n in range(len(poses)):
                if rng.random() < SHARE:
                    seen = np.flatnonzero(poses[n, :, 2] > 0)
                    if len(seen):
                        poses[n, rng.choice(seen), :2] = (rng.uniform(0, w), rng.uniform(0, h))
            views.append(replace(view, poses=poses))
        out.append(replace(frame, views=tuple(views)))
    return out


def joint_errors(frames, preds) -> np.ndarray:
    errs = []
    for frame, pred in zip(frames, preds):
        if not len(pred.poses):
            continue
        d = np.linalg.norm(pred.poses[:, None] - frame.gt.poses[None], axis=-1)  # (P, G, J)
        g = d.mean(-1).argmin(1)
        for p in range(len(pred.poses)):
            if d[p, g[p]].mean() <= MATCH_MM:
                errs.append(d[p, g[p]][pred.valid[p]])
    return np.concatenate(errs) if errs else np.zeros(0)


def main() -> None:
    warnings.filterwarnings("ignore")
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    clean = generate_frames(SceneConfig(num_people=(3, 4), num_views=5, seed=11), n)
    bad = corrupted(clean)
    moved = sum(int((a.poses != b.poses).any(axis=(1, 2)).sum()) for f, g in zip(clean, bad)
                for a, b in zip(f.views, g.views))
    total = sum(v.num_detections for f in clean for v in f.views)
    print(f"{n} frames, {total} detections, {moved} with one joint moved")
    print("| method | clean: mean mm / > 100 mm / > 300 mm | one wrong joint in 20 % of detections |")
    print("|---|---|---|")
    for name, changes in RUNS:
        method = make_method(name, PipelineConfig(**changes))
        cells = []
        for frames in (clean, bad):
            preds, _ = run_method(method, frames, progress=False)
            e = joint_errors(frames, preds)
            cells.append(f"{e.mean():.1f} / {100 * (e > 100).mean():.2f} % / {100 * (e > 300).mean():.2f} % ({len(e)})")
        label = name + "".join(f", {k} = {v:g}" for k, v in changes.items())
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
