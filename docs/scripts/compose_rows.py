"""Re-measure the compose and compose+stage2 rows of the Stage II synthetic and Panoptic tables (docs/results.md).

Usage: ``python docs/scripts/compose_rows.py OUT.json`` (1 torch thread, ~3 min on 2 cores).
"""
import json, sys
import torch
from dispose.data.paths import default_data_root
from dispose.experiments.stage2 import (Row, _refiner, panoptic_eval_frames, pose_table, run_rows,
                                        synthetic_eval_frames, to_json)
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.refine import with_stage2
torch.set_num_threads(1)
base = make_method("compose", PipelineConfig())
rows = [Row("compose (training-free)", base), Row("compose+stage2 [shipped]", with_stage2(base, _refiner(None)))]
out = {}
for name, frames in (("synthetic", synthetic_eval_frames(60)), ("panoptic", panoptic_eval_frames(default_data_root()))):
    res = run_rows(rows, frames)
    print(name, len(frames)); print(pose_table(res)); out[name] = to_json(res)
json.dump(out, open(sys.argv[1], "w"), indent=1, default=str)
