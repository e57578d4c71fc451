"""Could a detection with neither hip still get a root candidate? Estimate the projected mid-hip from the neck,
the shoulders and the calibration's vertical (no hips), on Panoptic ground truth seen by the CMU0 cameras.

Direction: the image of the world's -z through the neck, (K R (0, 0, -1))[:2] - neck * (K R (0, 0, -1))[2], which
needs no depth. Length: a ratio (the median over the data) times a 2D scale of the person: the shoulder width, the
nose-neck distance, or the larger of the shoulder width and 1.6 x nose-neck. Errors are relative to the projected
neck-to-mid-hip length of the same person and view.
"""
import warnings

import numpy as np
import torch

from dispose.data.panoptic import load_panoptic
from dispose.data.paths import default_data_root
from dispose.geometry.cameras import project_points

warnings.simplefilter("ignore")
NECK, NOSE, HIP, LSH, RSH = 0, 1, 2, 3, 9  # Panoptic-15
USED = [NECK, NOSE, HIP, LSH, RSH]
FRAMES_PER_SEQUENCE = 40

rows = []
for seq in ("160906_band2", "160422_ultimatum1"):
    frames = load_panoptic(default_data_root() / "panoptic" / seq, setup="CMU0")
    for f in frames[:: max(1, len(frames) // FRAMES_PER_SEQUENCE)]:
        cams, poses, visible = f.cameras, torch.as_tensor(f.gt.poses, dtype=torch.float64), f.gt.visible  # mm
        uv, depth = project_points(poses.reshape(-1, 3), cams.K, cams.R, cams.t, cams.dist)
        uv = uv.reshape(len(cams.names), poses.shape[0], -1, 2).numpy()
        down = (cams.K @ cams.R @ torch.tensor([0.0, 0.0, -1.0], dtype=cams.K.dtype)).numpy()  # (V, 3)
        for v in range(uv.shape[0]):
            W, H = cams.image_size[v].tolist()
            for p in range(poses.shape[0]):
                q = uv[v, p]
                inside = ((q[USED, 0] > 0) & (q[USED, 0] < W) & (q[USED, 1] > 0) & (q[USED, 1] < H)).all()
                if not inside or not visible[p, USED].all():
                    continue
                d = down[v, :2] - q[NECK] * down[v, 2]
                d = d / np.linalg.norm(d)
                hip = q[HIP] - q[NECK]
                rows.append((np.linalg.norm(hip), np.linalg.norm(q[LSH] - q[RSH]), np.linalg.norm(q[NOSE] - q[NECK]),
                             hip @ d, np.linalg.norm(hip - d * (hip @ d))))
torso, shoulders, head, along, across = np.array(rows).T
print(f"{len(rows)} person-views")
print(f"direction: distance of the mid-hip from the vertical line through the neck / torso: "
      f"median {np.median(across / torso):.3f}, 90th percentile {np.percentile(across / torso, 90):.3f}")
for name, scale in (("shoulder width", shoulders), ("nose-neck", head),
                    ("max(shoulder width, 1.6 nose-neck)", np.maximum(shoulders, 1.6 * head))):
    ratio = np.median(along / scale)
    err = np.abs(ratio * scale - along) / torso
    print(f"length from {name}: ratio {ratio:.2f}; |error| / torso: median {np.median(err):.3f}, "
          f"90th percentile {np.percentile(err, 90):.3f}")
