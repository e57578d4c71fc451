"""Stage I (shipped checkpoint) on synthetic V-camera frames with DecodeConfig.relative_threshold = REL.

Usage: ``python docs/scripts/decode_threshold.py V REL N`` (N frames, seed 0, up to 4 people, 1 thread);
REL = 0 is the release's absolute threshold. Prints mAP, Recall@500 and MPJPE (docs/results.md, Stage I 4).
"""
import sys, torch, warnings
warnings.simplefilter("ignore")
torch.set_num_threads(1)
from dataclasses import replace
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.learned import make_learned_method
from dispose.pipeline.run import score_panoptic15
V, rel, n = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
frames = generate_frames(SceneConfig(num_people=(1, 4), num_views=V, seed=0), n)
m = make_learned_method("dispose-stage1")
m.model.cfg = replace(m.model.cfg, decode=replace(m.model.cfg.decode, relative_threshold=rel))
preds = m.predict_batch(frames)
s = score_panoptic15(frames, preds)
print(V, rel, "mAP", round(100 * s.pose.map, 1), "R500", round(100 * s.pose.recall500, 1), "MPJPE", round(s.pose.mpjpe, 1))
