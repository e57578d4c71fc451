"""Identity switches of the tracks (pipeline.run.assign_tracks) on Shelf's test frames and on Panoptic frames
with simulated detections, at the recording's frame rate and with frames left out (every STEP-th frame:
people move STEP times farther between the frames the tracker sees) (docs/results.md, "Tracks across
frames").

    python docs/scripts/tracking_check.py [METHODS]   (default mvpose,dispose; ~3 min)
"""
from __future__ import annotations

import sys
import warnings

from dispose.cli.datasets import load_dataset_frames
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import run_spec, score_identities

STEPS = (1, 2, 5, 10, 25)

warnings.filterwarnings("ignore")
methods = sys.argv[1].split(",") if len(sys.argv) > 1 else ["mvpose", "dispose"]
print("| data | method | " + " | ".join(f"every {s}" for s in STEPS) + " |")
print("|---|---|" + "---|" * len(STEPS))
for data, seed in (("shelf", None), ("panoptic", 0)):
    frames, _ = load_dataset_frames(data, None, None, seed)
    for method in methods:
        preds, _ = run_spec(MethodSpec(method, PipelineConfig()), frames, progress=False)
        cells = []
        for step in STEPS:
            keep = [k for k, f in enumerate(frames) if (f.index - frames[0].index) % step == 0]
            ids = score_identities([frames[k] for k in keep], [preds[k] for k in keep])
            cells.append(f"{ids.id_switches} / {ids.tracks_per_person:.2f} ({ids.matched} of {ids.person_frames})")
        print(f"| {data} | {method} | " + " | ".join(cells) + " |")
print("cells: identity switches / tracks per person (person-frames matched within 500 mm of all)")
