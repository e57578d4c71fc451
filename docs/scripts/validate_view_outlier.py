"""Check the Shelf-chosen view_outlier_px on non-Shelf data: synthetic (held-out seed) and Panoptic band1+band2 (simulated)."""
from dataclasses import replace
import torch
torch.set_num_threads(1)
from dispose.data.synthetic import SceneConfig, generate_frames, simulate_detections
from dispose.data.panoptic import load_panoptic
from dispose.data.paths import default_data_root
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method, score_panoptic15

root = default_data_root() / "panoptic"
pan = simulate_detections(load_panoptic(root / "160906_band1") + load_panoptic(root / "160906_band2"), seed=7)
syn = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=99), 80)
for px in (0.0, 16.0, 32.0, 64.0):
    base = PipelineConfig()
    cfg = replace(base, triangulation=replace(base.triangulation, view_outlier_px=px))
    m = make_method("mvpose", cfg)
    out = []
    for name, fr in (("synthetic", syn), ("panoptic", pan)):
        preds, _ = run_method(m, fr, progress=False)
        s = score_panoptic15(fr, preds)
        out.append(f"{name}: MPJPE {s.pose.mpjpe:.2f} mm, mAP {100*s.pose.map:.2f}")
    print(f"view_outlier_px={px:5.1f}  " + "; ".join(out), flush=True)
