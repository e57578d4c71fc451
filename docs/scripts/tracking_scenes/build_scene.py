"""Temporal multi-person scenes for the tracker, built with the public dispose API only (docs/results.md,
"Tracks across frames: walking scenes"): a 5-camera ring (native calibration), people walking, running,
crossing, hidden and coming back, projected into every camera with pixel noise, dropped joints and
detections, written as COCO keypoint files (one per camera) with the ground truth beside them.

    python docs/scripts/tracking_scenes/build_scene.py SCENARIO OUTDIR [FRAMES]
        -> OUTDIR/calib.json, OUTDIR/dets/<camera>.json, OUTDIR/gt.npz (poses (T, K, 15, 3) mm, present (K, T))

SCENARIO: cross, close, runner, leave, occlude, sprint, steal (see ``scenario``). run.sh builds, predicts and
scores them all.
"""
import sys
from pathlib import Path

import numpy as np
import torch

from dispose.data.calibration import write_native_calibration
from dispose.data.coco import write_coco_detections
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.geometry import Cameras

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests"))
from coco_helpers import p15_to_coco  # noqa: E402 (the tests' Panoptic-15 -> COCO-17 conversion)


def standing_poses(n):
    """n standing Panoptic-15 poses, centred on their mid-hip (x, y)."""
    out, s = [], 0
    while len(out) < n:
        p = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=s), 1)[0].gt.poses[0]
        s += 1
        if p[0, 2] > 1250:
            p = p.copy()
            p[:, :2] -= p[2, :2]
            out.append(p)
    return out


def rig(V=5, radius=4500.0, height=2500.0):
    a = np.arange(V) * 2 * np.pi / V
    eye = np.stack([radius * np.cos(a), radius * np.sin(a), np.full(V, height)], 1)
    target = np.tile([0.0, 0.0, 900.0], (V, 1))
    return Cameras.from_lookat(eye=torch.tensor(eye), target=torch.tensor(target), focal=1000.0,
                               image_size=(1920, 1080), names=[f"cam{i}" for i in range(V)])


def line(p0, p1, T, t0=0, t1=None):
    """positions (T, 2) moving p0 -> p1 between frames t0..t1 (standing still before/after)."""
    t1 = T - 1 if t1 is None else t1
    s = np.clip((np.arange(T) - t0) / max(t1 - t0, 1), 0, 1)[:, None]
    return np.asarray(p0, float) + s * (np.asarray(p1, float) - np.asarray(p0, float))


def scenario(name, T):
    """Return roots (K, T, 2) mm and present (K, T) bool, plus a description."""
    present = None
    if name == "cross":
        # A and B walk perpendicular lines (50 mm/frame) whose closest approach is ~500 mm;
        # C and D walk side by side (600 mm apart) in the opposite direction of A; E and F head-on, 450 mm lateral.
        v = 50.0
        c = T // 2
        A = np.stack([np.linspace(-v * c, v * (T - c), T), np.full(T, 250.0)], 1)
        B = np.stack([np.full(T, 250.0 + 250.0 / np.sqrt(2) * 0), np.linspace(-v * c, v * (T - c), T)], 1)
        # make B's closest approach 500 mm: shift B's time so that B passes x=... simple: offset B in x
        B[:, 0] = -250.0
        # A at (x,250) and B at (-250,y): at time c A=(0,250), B=(-250,0): dist = 354... shift B by 7 frames
        B = np.roll(B, 0, 0)
        B[:, 1] = np.linspace(-v * c, v * (T - c), T) - 7 * v
        C = np.stack([np.linspace(2000, -2000, T), np.full(T, -1500.0)], 1)
        D = C + [0, -600.0]
        E = np.stack([np.linspace(-2000, 2000, T), np.full(T, 1500.0)], 1)
        F = np.stack([np.linspace(2000, -2000, T), np.full(T, 1950.0)], 1)
        roots = np.stack([A, B, C, D, E, F])
    elif name == "runner":
        # R runs 200 mm/frame on a straight line, then turns (arc); W walks 50 mm/frame crossing its path.
        # R is missed by every camera for frames 20-21 (gap 3) and 45-48 (gap 5); missed in 2 cameras 30-35.
        p = [np.array([-3000.0, -800.0])]
        h = 0.0
        for t in range(1, T):
            if 25 <= t < 45:
                h += np.pi / 20  # half-turn over 20 frames
            p.append(p[-1] + 200.0 * np.array([np.cos(h), np.sin(h)]) * (0.5 if t > 60 else 1.0))
        R = np.stack(p)
        W = np.stack([np.full(T, 0.0), np.linspace(-2500, 2500, T)], 1)
        J = np.stack([np.linspace(-2000, 2000, T), np.full(T, 2350.0)], 1)  # walker the runner passes after its turn
        roots = np.stack([R, W, J])
        present = np.ones(roots.shape[:2], bool)
        present[0, 20:22] = False
        present[0, 45:49] = False
    elif name == "leave":
        # L1 leaves (undetected) for 15 frames and returns where it left; L2 gone 35 frames;
        # L3 gone 12 frames but keeps walking (80 mm/frame) -> returns ~1 m away; S stands next to where L1 left.
        L1 = np.stack([np.linspace(-2000, 0, T), np.full(T, 0.0)], 1)
        L1[20:] = L1[20]  # stops at its exit point and stays (reappears there)
        L1[35:] = L1[20] + np.stack([np.linspace(0, 1500, T - 35), np.zeros(T - 35)], 1)
        L2 = np.stack([np.full(T, 1500.0), np.linspace(-1500, 1500, T)], 1)
        L3 = np.stack([np.linspace(2000, -2000, T), np.full(T, -1800.0)], 1)
        S = L1[20] + np.array([0.0, 600.0])
        S = np.tile(S, (T, 1))
        roots = np.stack([L1, L2, L3, S])
        present = np.ones(roots.shape[:2], bool)
        present[0, 21:36] = False  # 15 frames
        present[1, 15:50] = False  # 35 frames
        present[2, 30:42] = False  # 12 frames while moving 12*~55 = 660 mm
    elif name == "close":
        # 4 people standing still ~500 mm apart in a square-ish cluster, swaying +-50 mm; one swaps place
        # slowly with a neighbour (they walk around each other at 30 mm/frame)
        base = np.array([[0, 0], [500, 0], [0, 500], [500, 500], [-500, 250]], float)
        t = np.arange(T)
        roots = np.tile(base[:, None], (1, T, 1))
        roots += 50 * np.stack([np.sin(t / 7 + k)[:, None] * [1, 0.5] for k in range(len(base))])
        # person 4 walks past the cluster (between 0 and 2?) at 400 mm from both: along x = -250... loops
        roots[4] = np.stack([np.full(T, -250.0 + 0), np.linspace(-1500, 2000, T)], 1)
        roots[4, :, 0] = -250.0 - 200  # passes 450 mm from persons 0/2's roots... (x=-450 vs 0)
    elif name == "occlude":
        # A and B walk head-on (70 mm/frame), 600 mm apart laterally; an occluder hides both while |x| < 700
        # (20 frames each, the crossing happens while hidden). C walks far away as a control.
        x = np.linspace(-2800, -2800 + 70 * (T - 1), T)
        A = np.stack([x, np.zeros(T)], 1)
        B = np.stack([-x, np.full(T, 600.0)], 1)
        C = np.stack([np.full(T, -1000.0), np.linspace(-2500, -2500 + 40 * (T - 1), T)], 1)
        C[:, 0] = 2500.0
        roots = np.stack([A, B, C])
        present = np.ones(roots.shape[:2], bool)
        present[0, np.abs(A[:, 0]) < 700] = False
        present[1, np.abs(B[:, 0]) < 700] = False
    elif name == "sprint":
        # S sprints 300 mm/frame (7.5 m/s at 25 fps) across, missed by every camera in single frames 20 and 40
        # (gap 2) and frames 55-56 (gap 3); W walks 50 mm/frame; R runs 200 mm/frame missed 30-31 (gap 3)
        S = np.stack([np.linspace(-3500, -3500 + 300 * 29, 30), np.full(30, 0.0)], 1)
        S = np.concatenate([S, S[::-1]] * 3)[:T]  # back and forth
        W = np.stack([np.linspace(-2000, 2000, T), np.full(T, 1500.0)], 1)
        R = np.stack([np.full(T, -2000.0), np.linspace(-2500, -2500 + 60 * (T - 1), T)], 1)
        R[:, 1] = np.concatenate([np.linspace(-2500, 2500, 25), np.linspace(2500, -2500, 25)] * 4)[:T]
        roots = np.stack([S, W, R])
        present = np.ones(roots.shape[:2], bool)
        present[0, [20, 40, 55, 56]] = False
        present[2, 30:32] = False
    elif name == "steal":
        # A walks +x (50 mm/frame) to X=(-550, 0) at frame 19, then stands there hidden (occluded) frames 20-43
        # and walks on from frame 44; runner R enters at frame 22 on the same line at 200 mm/frame and passes X
        # at frame 37 (7 frames before A reappears); nobody overlaps.
        t = np.arange(T)
        ax = np.where(t < 20, -1500 + 50 * t, np.where(t < 44, -550, -550 + 50 * (t - 44)))
        A = np.stack([ax, np.zeros(T)], 1).astype(float)
        rx = -3500 + 200 * (t - 22.0)
        R = np.stack([np.clip(rx, -3500, 3900), np.full(T, 0.0)], 1)
        roots = np.stack([A, R])
        present = np.ones(roots.shape[:2], bool)
        present[0, 20:44] = False
        present[1] = (t >= 22) & (rx < 3900)
    else:
        raise SystemExit(f"unknown scenario {name}")
    if present is None:
        present = np.ones(roots.shape[:2], bool)
    return roots, present


def main():
    name, out = sys.argv[1], Path(sys.argv[2])
    T = int(sys.argv[3]) if len(sys.argv) > 3 else 80
    rng = np.random.default_rng(0)
    cams = rig()
    V = len(cams.names)
    roots, present = scenario(name, T)
    K = roots.shape[0]
    base = standing_poses(K)
    poses = np.zeros((T, K, 15, 3))
    for k in range(K):
        vel = np.gradient(roots[k], axis=0)
        h = None
        for t in range(T):
            # face the walking direction; turn at most 20 deg per frame (no on-the-spot flips)
            want = np.arctan2(vel[t, 1], vel[t, 0]) if np.linalg.norm(vel[t]) > 15 else (0.0 if h is None else h)
            if h is None:
                h = want
            h = h + np.clip((want - h + np.pi) % (2 * np.pi) - np.pi, -np.radians(20), np.radians(20))
            c, s = np.cos(h), np.sin(h)
            Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            poses[t, k] = base[k] @ Rz.T + [roots[k, t, 0], roots[k, t, 1], 0]
    poses += rng.normal(0, 10, poses.shape)  # small body motion
    # per-camera misses: random whole-detection drops (2%), and scripted ones
    cam_miss = rng.random((T, K, V)) < 0.02
    if name == "runner":
        cam_miss[30:36, 0, :2] = True
    if name == "cross":
        cam_miss[35:40, 1, 1:3] = True  # B missed in 2 cams right around the crossing
    if name == "close":
        cam_miss[10:15, 0, 0:2] = True
    dets = {}
    for t in range(T):
        uv, depth = cams.project(torch.as_tensor(poses[t]))
        uv, depth = uv.numpy(), depth.numpy()  # (V, K, J, 2), (V, K, J)
        per_cam = []
        for v in range(V):
            rows = []
            for k in range(K):
                if not present[k, t] or cam_miss[t, k, v]:
                    continue
                xy = uv[v, k] + rng.normal(0, 3.0, (15, 2))
                sc = rng.uniform(0.6, 0.95, 15)
                inside = (depth[v, k] > 0) & (xy[:, 0] >= 0) & (xy[:, 0] < 1920) & (xy[:, 1] >= 0) & (xy[:, 1] < 1080)
                sc[~inside | (rng.random(15) < 0.05)] = 0.0
                xy[sc == 0] = 0.0
                if (sc > 0).sum() < 5:
                    continue
                rows.append(p15_to_coco(np.concatenate([xy, sc[:, None]], 1)))
            rng.shuffle(rows)  # detection order means nothing
            per_cam.append(np.stack(rows) if rows else np.zeros((0, 17, 3)))
        dets[t] = per_cam
    out.mkdir(parents=True, exist_ok=True)
    write_native_calibration(cams, out / "calib.json")
    write_coco_detections(out / "dets", cams.names, dets)
    np.savez(out / "gt.npz", poses=poses, present=present, roots=roots)
    # report min pairwise root distance per pair and speeds
    sp = np.linalg.norm(np.diff(roots, axis=1), axis=-1)
    print(f"{name}: T={T} K={K} V={V}; speed mm/frame per person (mean/max):",
          [f"{a:.0f}/{b:.0f}" for a, b in zip(sp.mean(1), sp.max(1))])
    for i in range(K):
        for j in range(i + 1, K):
            both = present[i] & present[j]
            d = np.linalg.norm(roots[i] - roots[j], axis=-1)
            d = np.where(both, d, np.inf)
            if d.min() < 1500:
                print(f"  pair {i}-{j}: closest {d.min():.0f} mm at frame {d.argmin()}")
    print("  absent frames per person:", [int((~p).sum()) for p in present])


if __name__ == "__main__":
    main()
