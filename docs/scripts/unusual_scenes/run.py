"""Run `dispose predict` on a scene built by surgical.py / sports.py / mixed_resolution.py and score it.

    SCENES=/tmp/scenes python docs/scripts/unusual_scenes/sports.py upright
    SCENES=/tmp/scenes python docs/scripts/unusual_scenes/run.py /tmp/scenes/s3_sports_upright dispose,mvpose

Prints per method: true / predicted / matched people (500 mm mean-joint gate, Hungarian matching), missed,
ghosts, MPJPE of the triangulated joints and with the single-view completions, detections used from the
wrong person; writes SCENE/results.json and each run's log in SCENE/out/.
"""
import os, sys; sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import run_all, METHODS
ms = sys.argv[2].split(',') if len(sys.argv) > 2 else METHODS
run_all(sys.argv[1], ms)
