"""Score a scene (built by surgical.py / sports.py / mixed_resolution.py) through the Python API with changed
pipeline settings, e.g. the anatomy filter off:

    python docs/scripts/unusual_scenes/variant.py /tmp/scenes/s1_surgical_lying_4cam_heavyocc compose drop_implausible=False
    python docs/scripts/unusual_scenes/variant.py SCENE mvpose anatomy.max_implausible_limbs=99

Each KEY=VALUE sets a PipelineConfig field (``anatomy.X`` a field of its AnatomyConfig; VALUE a Python
literal). Prints people found / true (Hungarian matching within 500 mm mean joint error), ghosts and the
MPJPE over the joints triangulated or completed.
"""
import ast
import sys
import warnings
from dataclasses import replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from dispose.data.calibration import load_calibration
from dispose.data.user_detections import load_user_frames
from dispose.pipeline.methods import PipelineConfig, make_method

scene, method = sys.argv[1], sys.argv[2]
cfg, changes = PipelineConfig(), {}
for arg in sys.argv[3:]:
    key, value = arg.split("=", 1)
    changes[key] = ast.literal_eval(value)
    if key.startswith("anatomy."):
        cfg = replace(cfg, anatomy=replace(cfg.anatomy, **{key.split(".", 1)[1]: changes[key]}))
    else:
        cfg = replace(cfg, **{key: changes[key]})
frames = load_user_frames(f"{scene}/dets", load_calibration(f"{scene}/calib.json"))
truth = np.load(f"{scene}/gt.npz")["gt"]  # (F, P, 15, 3) mm, NaN where a person is absent
predict = make_method(method, cfg)
found = true = predicted = 0
errors = []
for frame in frames:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = predict(frame)
    people = [g for g in truth[frame.index] if not np.isnan(g).all()]
    true += len(people)
    predicted += len(p.poses)
    if not len(p.poses) or not people:
        continue
    est = np.where((p.valid | p.completed)[..., None], p.poses, np.nan)
    cost = np.array([[np.nanmean(np.linalg.norm(e - g, axis=1)) for g in people] for e in est])
    for a, b in zip(*linear_sum_assignment(cost)):
        if cost[a, b] < 500:
            found += 1
            d = np.linalg.norm(est[a] - people[b], axis=1)
            errors.extend(d[np.isfinite(d)])
print(f"{scene} {method} {changes}: found {found}/{true}, predicted {predicted}, ghosts {predicted - found}, "
      f"MPJPE {np.mean(errors):.1f} mm")
