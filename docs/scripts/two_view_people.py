"""Measure the pipeline's check of two-view people (PoseTriangulationConfig.pair_*), off vs on.

Usage: ``python docs/scripts/two_view_people.py [METHODS [SETTINGS]]`` (default methods
``compose,mvpose,dispose-stage1,dispose``, settings ``off,error,nearer,on``; ~15 min on 2 cores).
Settings: ``off`` (no check), ``error`` (only the reprojection-error test, ``pair_outlier_px``),
``nearer`` (that test and the reclaim by a person of more views only when it is nearer to the
camera, ``pair_reclaim_nearer_only=True``), ``no-cross`` (all but the crossed-pair test,
``pair_cross_reclaim=False``), ``unseen`` (the shipped checks and the opt-in final test of pairs that
other cameras should see but do not detect, ``pair_unseen_views=2``), ``on`` (the shipped checks: the
reclaim by any such person and the crossed-pair test).
Data: Shelf test frames (real BODY25, PCP),
``dispose eval panoptic --simulate-detections 0`` and ``dispose eval synthetic`` frames (mAP, Recall@500,
MPJPE), a synthetic crowd (150 frames, 4-6 people >= 35 cm apart on 2.5 x 2.5 m, seed 77) and
synthetic frames (60, 2-4 people, seed 11) where camera 0 also sees 3 onlookers that no other camera
sees (people 1.5-3 m from the scene centre, projected into camera 0 only), and synthetic 3-camera
frames (100, 2-4 people, seed 13). For the synthetic sets it
also counts the people predicted against the true ones, the ghosts (predicted roots > 500 mm from
every true root) and the true people missed (no predicted root within 500 mm).
"""
import dataclasses
import sys
import warnings
from dataclasses import replace

import numpy as np
import torch

from dispose.cli.datasets import load_dataset_frames
from dispose.data.frames import ViewDetections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py

ONLOOKER_SCORE = 0.8  # keypoint score of the onlookers' detections

warnings.filterwarnings("ignore")
torch.set_num_threads(1)


def with_onlookers(frames, donors, count: int, seed: int = 0):
    """``frames`` where camera 0 also detects ``count`` people of ``donors`` (moved 1.5-3 m from the scene
    centre), whom no other camera detects (simulator identity -1, as false positives)."""
    rng = np.random.default_rng(seed)
    out = []
    for f, donor in zip(frames, donors):
        cams = f.cameras
        poses = torch.as_tensor(donor.gt.poses[:count], dtype=cams.dtype)  # (n, 15, 3) mm
        centre = torch.as_tensor(f.gt.poses[:, 2].mean(0), dtype=cams.dtype)
        for i in range(poses.shape[0]):
            angle, radius = rng.uniform(0, 2 * np.pi), rng.uniform(1500, 3000)
            shift = centre + torch.tensor([radius * np.cos(angle), radius * np.sin(angle), 0.0]) - poses[i, 2]
            poses[i, :, :2] += shift[:2]
        uv, depth = cams.project(poses)  # (V, n, 15, 2), (V, n, 15)
        det = torch.cat([uv[0], torch.full(uv.shape[1:3] + (1,), ONLOOKER_SCORE, dtype=uv.dtype)], -1).numpy()
        W, H = cams.image_size[0].tolist()
        inside = (det[..., 0] > 0) & (det[..., 0] < W) & (det[..., 1] > 0) & (det[..., 1] < H)
        det = det[(depth[0] > 0).all(-1).numpy() & (inside.mean(-1) > 0.8)]
        v0 = f.views[0]
        views = (ViewDetections(poses=np.concatenate([v0.poses, det]), source_joint_set=v0.source_joint_set,
                                person_ids=np.concatenate([v0.person_ids, -np.ones(len(det), np.int64)])),
                 *f.views[1:])
        out.append(dataclasses.replace(f, views=views))
    return out


SETTINGS = {"off": dict(pair_outlier_px=0.0, pair_reclaim=False, pair_cross_reclaim=False),
            "error": dict(pair_reclaim=False, pair_cross_reclaim=False),
            "nearer": dict(pair_reclaim_nearer_only=True), "no-cross": dict(pair_cross_reclaim=False),
            "unseen": dict(pair_unseen_views=2), "on": {}}
def datasets():
    for name, seed in (("shelf", None), ("panoptic", 0), ("synthetic", 0)):
        yield name, name, load_dataset_frames(name, None, None, seed)[0]
    crowd = SceneConfig(num_people=(4, 6), area_mm=(2500.0, 2500.0), min_root_distance_mm=350.0, seed=77)
    yield "crowd (150 frames, 4-6 people)", "synthetic", generate_frames(crowd, 150)
    frames = generate_frames(SceneConfig(num_people=(2, 4), num_views=5, seed=11), 60)
    donors = generate_frames(SceneConfig(num_people=(3, 3), num_views=5, seed=12), 60)
    yield "onlookers (60 frames, 3 in camera 0)", "synthetic", with_onlookers(frames, donors, 3)
    yield "3 cameras (100 frames, 2-4 people)", "synthetic", generate_frames(
        SceneConfig(num_people=(2, 4), num_views=3, seed=13), 100)


if __name__ == "__main__":
    methods = (sys.argv[1] if len(sys.argv) > 1 else "compose,mvpose,dispose-stage1,dispose").split(",")
    settings = (sys.argv[2] if len(sys.argv) > 2 else ",".join(SETTINGS)).split(",")
    print("| data | method | two-view check | score | people |\n|---|---|---|---|---|")
    for label, kind, frames in datasets():
        for name in methods:
            for setting in settings:
                cfg = PipelineConfig()
                cfg = replace(cfg, triangulation=replace(cfg.triangulation, **SETTINGS[setting]))
                preds, _ = run_method(make_method(name, cfg), frames, progress=False)
                people = (counts_text(frames, preds) if kind != "shelf"  # Shelf's truth is Shelf-14, partial
                          else f"{sum(p.poses.shape[0] for p in preds)} predicted")
                print(f"| {label} | {name} | {setting} | {score_text(kind, frames, preds)} | {people} |", flush=True)
