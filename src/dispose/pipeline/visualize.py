"""Figures: 3D skeletons and their reprojection over every view (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from dispose.data.frames import Frame  # noqa: E402
from dispose.data.skeletons import PANOPTIC15  # noqa: E402
from dispose.pipeline.output import FramePrediction  # noqa: E402

_COLORS = plt.get_cmap("tab10")


def _draw_skeleton_2d(ax, uv: np.ndarray, ok: np.ndarray, color, lw: float = 1.5, ls: str = "-") -> None:
    for a, b in PANOPTIC15.limbs:
        if ok[a] and ok[b]:
            ax.plot(uv[[a, b], 0], uv[[a, b], 1], color=color, lw=lw, ls=ls)


def _person_colors(pred: FramePrediction) -> list:
    """One colour per person: by its track (the same track, the same colour in every figure; 10 colours,
    so tracks 10 apart share one), else by its position in the frame."""
    keys = pred.track if pred.track is not None else range(pred.poses.shape[0])
    return [_COLORS(int(k) % 10) for k in keys]


def plot_frame(frame: Frame, pred: FramePrediction, path: str | Path, title: str = "") -> None:
    """Save a PNG: a 3D view of predicted (solid) and ground-truth (dashed, black) skeletons,
    and per camera the 2D detections (grey) with the reprojected predictions (colour: the person's
    track when ``pred.track`` is set, labelled at the person's neck in 3D)."""
    V = frame.num_views
    cols = min(V, 4)
    rows = 1 + (V + cols - 1) // cols
    fig = plt.figure(figsize=(4 * cols, 3.4 * rows))
    ax3d = fig.add_subplot(rows, 1, 1, projection="3d")
    if frame.gt is not None and frame.gt.joint_set == "panoptic15":
        for k in range(frame.gt.num_people):
            g, vis = frame.gt.poses[k], frame.gt.visible[k]
            for a, b in PANOPTIC15.limbs:
                if vis[a] and vis[b]:
                    ax3d.plot(*g[[a, b]].T, color="k", lw=1, ls="--")
    valid = pred.valid if pred.valid is not None else np.ones(pred.poses.shape[:2], bool)
    colors = _person_colors(pred)
    for k in range(pred.poses.shape[0]):
        p = pred.poses[k]
        for a, b in PANOPTIC15.limbs:
            if valid[k, a] and valid[k, b]:
                ax3d.plot(*p[[a, b]].T, color=colors[k], lw=2)
        if pred.track is not None:
            ax3d.text(*p[PANOPTIC15.joints.index("neck")], f" track {int(pred.track[k])}", color=colors[k], fontsize=9)
    pts = [pred.poses[valid]] + ([frame.gt.poses[frame.gt.visible]] if frame.gt is not None else [])
    pts = np.concatenate([p.reshape(-1, 3) for p in pts]) if sum(p.size for p in pts) else np.zeros((1, 3))
    lo, hi = pts.min(0), pts.max(0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 500.0) * 1.1
    for setter, c in zip((ax3d.set_xlim, ax3d.set_ylim, ax3d.set_zlim), mid):
        setter(c - half, c + half)
    ax3d.set_box_aspect((1, 1, 1))
    ax3d.set_xlabel("x (mm)")
    ax3d.set_ylabel("y (mm)")
    ax3d.set_zlabel("z (mm)")
    ax3d.set_title(title or f"frame {frame.index}: {pred.poses.shape[0]} people")
    if pred.poses.shape[0]:
        uv, depth = frame.cameras.project(torch.as_tensor(pred.poses, dtype=torch.float64))
        uv, depth = uv.numpy(), depth.numpy()
    for v in range(V):
        ax = fig.add_subplot(rows, cols, cols + v + 1)
        W, H = frame.cameras.image_size[v].tolist()
        img_path = frame.image_paths[v] if frame.image_paths else None
        if img_path is not None and Path(img_path).is_file():
            ax.imshow(plt.imread(str(img_path)))
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        det = frame.views[v].poses
        for n in range(det.shape[0]):
            _draw_skeleton_2d(ax, det[n, :, :2], det[n, :, 2] > 0, "0.6", lw=1)
        for k in range(pred.poses.shape[0]):
            ok = valid[k] & (depth[v, k] > 0)
            _draw_skeleton_2d(ax, uv[v, k], ok, colors[k], lw=1.5)
        ax.set_title(frame.cameras.names[v], fontsize=9)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_frames(frames: Sequence[Frame], preds: Sequence[FramePrediction], folder: str | Path,
                max_figures: int = 10) -> list[Path]:
    """:func:`plot_frame` for at most ``max_figures`` frames, evenly spaced over the sequence
    (first and last included), as ``folder/frame_<index>.png``; returns the paths."""
    from dispose.data.recording import evenly_spaced
    folder = Path(folder)
    paths = []
    for i in (evenly_spaced(len(frames), max_figures) if frames else []):
        path = folder / f"frame_{frames[i].index:06d}.png"
        plot_frame(frames[i], preds[i], path)
        paths.append(path)
    return paths
