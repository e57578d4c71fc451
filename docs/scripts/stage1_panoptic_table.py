"""The Stage I camera-generalisation table of docs/results.md from the experiment's JSON.

Usage: ``python docs/scripts/stage1_panoptic_table.py runs/stage1_eval/panoptic_cmu0.json`` (the JSON that
``python -m dispose.experiments.stage1 panoptic ... --json`` writes).
"""
import json
import sys

LABELS = {"dispose-stage1: Stage I decoded roots": "Stage I CMU0 ckpt (decoded roots)",
          "dispose-stage1: mid-hip of triangulated pose": "Stage I CMU0 ckpt (pose mid-hip)",
          "mvpose: mid-hip of triangulated pose": "mvpose (pose mid-hip)"}

data = json.load(open(sys.argv[1]))
print("| rig | views | method (roots) | AP25 | AP50 | AP100 | mAP | Recall@500 | MDE mm | correct edges % | "
      "frames w/ error % | mixed / edges | ms/frame |")
print("|---" * 13 + "|")
for rig, block in data.items():
    if not isinstance(block, dict) or "rows" not in block:
        continue
    for row in block["rows"]:
        r, a = row["root"], row["association"]
        print(f"| {rig} | {block['views']} | {LABELS.get(row['label'], row['label'])} | {100 * r['ap']['25']:.1f} | "
              f"{100 * r['ap']['50']:.1f} | {100 * r['ap']['100']:.1f} | {100 * r['map']:.1f} | "
              f"{100 * r['recall500']:.1f} | {r['mde']:.1f} | {100 * a['correct_edge_rate']:.1f} | "
              f"{100 * a['frame_error_rate']:.1f} | {a['num_edges_mixed']}/{a['num_edges']} | {row['ms_per_frame']:.0f} |")
