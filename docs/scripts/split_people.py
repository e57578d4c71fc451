"""Measure the merge of split people (PoseTriangulationConfig.merge_split_mm), off (0) vs on (150 mm).

Usage: ``python docs/scripts/split_people.py [METHODS [SETS]]`` (default methods
``mvpose,compose,dispose``; sets ``lone,standard``; ~30 min on 2 cores).
``lone``: synthetic 5-camera frames of one person (60 frames, seed 31), without false positives
(``DetectionNoiseConfig(false_positive_rate=0)``) and with the default detector model; scores and
predicted / true people, ghosts, misses; plus the frames with more than one predicted person.
``standard``: the sets of docs/scripts/two_view_people.py.
"""
import sys
import time
from dataclasses import replace

from dispose.data.synthetic import DetectionNoiseConfig, SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method

from score_text import counts_text, score_text  # docs/scripts/score_text.py
from two_view_people import datasets  # docs/scripts/two_view_people.py (its table runs only as a script)


def lone_sets():
    clean = SceneConfig(num_people=(1, 1), num_views=5, seed=31, noise=DetectionNoiseConfig(false_positive_rate=0.0))
    yield "one person, no false positives (60 frames)", "synthetic", generate_frames(clean, 60)
    yield "one person, default detector (60 frames)", "synthetic", generate_frames(replace(clean, noise=DetectionNoiseConfig()), 60)


methods = (sys.argv[1] if len(sys.argv) > 1 else "mvpose,compose,dispose").split(",")
sets = (sys.argv[2] if len(sys.argv) > 2 else "lone,standard").split(",")
print("| data | method | merge_split_mm | score | people | ms/frame |\n|---|---|---|---|---|---|")
for group in sets:
    for label, kind, frames in (lone_sets() if group == "lone" else datasets()):
        for name in methods:
            for mm in (0.0, 150.0):
                base = PipelineConfig()
                cfg = replace(base, triangulation=replace(base.triangulation, merge_split_mm=mm))
                start = time.perf_counter()
                preds, _ = run_method(make_method(name, cfg), frames, progress=False)
                ms = (time.perf_counter() - start) / len(frames) * 1000
                if kind == "shelf":
                    people = f"{sum(p.poses.shape[0] for p in preds)} predicted"
                else:
                    many = sum(p.poses.shape[0] > f.gt.num_people for f, p in zip(frames, preds))
                    people = f"{counts_text(frames, preds)}; {many} frames with more predicted than true"
                print(f"| {label} | {name} | {mm:g} | {score_text(kind, frames, preds)} | {people} | {ms:.0f} |",
                      flush=True)
