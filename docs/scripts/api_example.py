"""The Python API from arrays to 3D poses (docs/api.md); run: python docs/scripts/api_example.py (writes predictions.json)."""
import numpy as np

from dispose.configio import config_to_dict
from dispose.data.frames import Frame, ViewDetections
from dispose.data.skeletons import to_face5, to_panoptic15
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.evaluation.pose_metrics import PoseEvaluator
from dispose.geometry import Cameras
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.output import read_predictions, write_predictions
from dispose.pipeline.run import run_method

# --- your calibration: per camera K (3, 3) px, world-to-camera R (3, 3) and t (3,) mm, OpenCV dist ---
scene = generate_frames(SceneConfig(num_people=(3, 3), num_views=5, seed=1), 4)  # stands in for your rig
K, R, t = scene[0].cameras.K.numpy(), scene[0].cameras.R.numpy(), scene[0].cameras.t.numpy()
dist = np.zeros((5, 5))                                      # k1 k2 p1 p2 k3 per camera
size = scene[0].cameras.image_size.numpy()                   # (5, 2) width, height px (or one (2,))
cams = Cameras.create(K, R, t, dist, image_size=size, names=[f"cam{i}" for i in range(5)])

# --- your detector's output: per camera an (N, 17, 3) COCO-17 array (x px, y px, score) ---
def coco17_of(view):                                         # (here: made from the synthetic detections)
    out = np.zeros((view.poses.shape[0], 17, 3))
    out[:, [5, 7, 9, 11, 13, 15]] = view.poses[:, [3, 4, 5, 6, 7, 8]]
    out[:, [6, 8, 10, 12, 14, 16]] = view.poses[:, [9, 10, 11, 12, 13, 14]]
    out[:, 0] = view.poses[:, 1]
    return out

frames = []
for f in scene:
    views = []
    for view in f.views:
        kp = coco17_of(view)
        views.append(ViewDetections(poses=to_panoptic15(kp, "coco17"), source_joint_set="coco17",
                                    face=to_face5(kp, "coco17")))
    frames.append(Frame(index=f.index, cameras=cams, views=tuple(views)))

method = make_method("dispose")                              # or "compose", "mvpose", "triangulate", ...
pred = method(frames[0])                                     # one frame (live use)
print(pred.poses.shape, pred.scores.round(2), pred.valid.all(1))   # (P, 15, 3) world mm
preds, timing = run_method(method, frames, progress=False)   # many frames, batched by 32
write_predictions("predictions.json", preds, "dispose", cameras=cams.names,  # names the views
                  settings={"pipeline_config": config_to_dict(PipelineConfig())})  # optional: how it was made
back = read_predictions("predictions.json")

ev = PoseEvaluator()                                         # against your own ground truth (mm)
for p, f in zip(back, scene):
    ev.add_frame(p.poses, p.scores, f.gt.poses, f.gt.visible)
print(ev.result())
