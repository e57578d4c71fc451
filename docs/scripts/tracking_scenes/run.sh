#!/bin/bash
# Build every walking scene into DIR, run `dispose predict --method METHOD` on it and score its tracks
# (docs/results.md, "Tracks across frames: walking scenes"; ~2 min with mvpose on 2 cores).
#     bash docs/scripts/tracking_scenes/run.sh DIR [METHOD]
set -e
here=$(dirname "$0"); dir=${1:?usage: run.sh DIR [METHOD]}; method=${2:-mvpose}
for s in cross close runner leave occlude sprint steal; do
  python "$here/build_scene.py" $s "$dir/$s" > /dev/null
  dispose predict --calibration "$dir/$s/calib.json" --detections "$dir/$s/dets" --out "$dir/${s}_$method.json" \
      --method $method --no-resume 2>&1 | grep "^wrote"
  python "$here/evaluate.py" "$dir/$s" "$dir/${s}_$method.json"
done
