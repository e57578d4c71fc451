"""Re-measure the dispose-stage1 and dispose rows of the Stage II synthetic and Panoptic tables (docs/results.md).

Usage: ``python docs/scripts/dispose_rows.py OUT.json [STAGE2_CHECKPOINT TAG]`` (1 torch thread, ~4 min on
2 cores); with a Stage II checkpoint, only the ``dispose`` row, with that Stage II, labelled ``[TAG]``.
"""
import json, sys
import torch
from dispose.data.paths import default_data_root
from dispose.experiments.stage2 import (Row, panoptic_eval_frames, pose_table, run_rows, synthetic_eval_frames,
                                        to_json)
from dispose.pipeline.learned import make_learned_method
from dispose.pipeline.methods import PipelineConfig
torch.set_num_threads(1)
cfg = PipelineConfig()
if len(sys.argv) > 2:
    rows = [Row(f"dispose (shipped Stage I + Stage II [{sys.argv[3]}])",
                make_learned_method("dispose", cfg, None, sys.argv[2]))]
else:
    rows = [Row("dispose-stage1 (shipped Stage I assoc. + training-free triangulation)",
                make_learned_method("dispose-stage1", cfg, None)),
            Row("dispose (shipped Stage I + Stage II [shipped])", make_learned_method("dispose", cfg, None, None))]
out = {}
for name, frames in (("synthetic", synthetic_eval_frames(60)), ("panoptic", panoptic_eval_frames(default_data_root()))):
    res = run_rows(rows, frames)
    print(name, len(frames)); print(pose_table(res)); out[name] = to_json(res)
json.dump(out, open(sys.argv[1], "w"), indent=1, default=str)
