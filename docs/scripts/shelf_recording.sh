#!/usr/bin/env bash
# Train Stage I / Stage II on Shelf's real BODY25 detections of test frames 300-449 (no ground truth:
# transductive self-supervision on the unlabelled detections), score on the disjoint frames 450-600.
# Usage: bash docs/scripts/shelf_recording.sh [RUNS_DIR [score]]   (~35 min on 2 cores; docs/results.md)
# "score": only score the runs RUNS_DIR already holds (~12 min), e.g. after a change of the pipeline.
set -euo pipefail
RUNS=${1:-runs}
ONLY_SCORE=${2:-}
S=${DISPOSE_DATA:-../shared/data}/shelf/openpose_body25
REC=(--calibration "$S/calibration_4da.json" --detections "$S" --frames 0:150)  # file frames 0-149 = Shelf 300-449
export OMP_NUM_THREADS=1
if [ "$ONLY_SCORE" != score ]; then
dispose train stage1 --out "$RUNS/stage1_shelfreal_a" "${REC[@]}"
dispose train stage1 --out "$RUNS/stage1_shelfreal_ft" --init shipped --steps 300 "${REC[@]}"
dispose train stage2 --out "$RUNS/stage2_shelfreal_a" "${REC[@]}"
dispose train stage2 --out "$RUNS/stage2_shelfreal_ft" --init shipped --steps 300 "${REC[@]}"
dispose train stage1 --out "$RUNS/stage1_shelfreal_mix" --synthetic-share 0.5 "${REC[@]}"
dispose train stage2 --out "$RUNS/stage2_shelfreal_mix" --synthetic-share 0.5 "${REC[@]}"
fi
OUT=$RUNS/shelf_recording_eval; mkdir -p "$OUT"
ev() { name=$1; shift; dispose eval shelf --frames 450:601 --workers 2 --json "$OUT/$name.json" "$@" > "$OUT/$name.log"; }
ev s1_shipped --method dispose-stage1
ev s1_scratch --method dispose-stage1 --checkpoint "$RUNS/stage1_shelfreal_a"
ev s1_ft --method dispose-stage1 --checkpoint "$RUNS/stage1_shelfreal_ft"
ev s1_mix --method dispose-stage1 --checkpoint "$RUNS/stage1_shelfreal_mix"
ev d_shipped --method dispose
ev d_s2scratch --method dispose --stage2-checkpoint "$RUNS/stage2_shelfreal_a"
ev d_s2ft --method dispose --stage2-checkpoint "$RUNS/stage2_shelfreal_ft"
ev d_s2mix --method dispose --stage2-checkpoint "$RUNS/stage2_shelfreal_mix"
ev d_both_scratch --method dispose --checkpoint "$RUNS/stage1_shelfreal_a" --stage2-checkpoint "$RUNS/stage2_shelfreal_a"
ev d_both_ft --method dispose --checkpoint "$RUNS/stage1_shelfreal_ft" --stage2-checkpoint "$RUNS/stage2_shelfreal_ft"
ev c_shipped --method compose+stage2
ev c_s2scratch --method compose+stage2 --stage2-checkpoint "$RUNS/stage2_shelfreal_a"
ev c_s2ft --method compose+stage2 --stage2-checkpoint "$RUNS/stage2_shelfreal_ft"
python - "$OUT"/*.json <<'PY'
import json, sys
print("| run | std Act 1 | Act 2 | Act 3 | Avg. | release-head Avg. | Recall@500 |")
print("|---|---|---|---|---|---|---|")
for path in sys.argv[1:]:
    d = json.load(open(path))
    a, r = d["pcp_voxelpose"]["actor_pcp"], d["pcp_dispose_release"]["actor_pcp"]
    avg = lambda x: 100 * (x["0"] + x["1"] + x["2"]) / 3
    print(f"| {path.rsplit('/', 1)[-1][:-5]} | {100*a['0']:.1f} | {100*a['1']:.1f} | {100*a['2']:.1f} | "
          f"{avg(a):.2f} | {avg(r):.2f} | {100*d['pcp_voxelpose']['recall500']:.1f} |")
PY
