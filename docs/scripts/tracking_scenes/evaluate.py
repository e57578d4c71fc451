"""Score the tracks of a dispose prediction file against a scene of build_scene.py: identity switches, tracks
per true person, tracks that jump between people, ghost tracks (predictions within 500 mm of a true person
count as that person); then the online Tracker run frame by frame on the same predictions (it must give the
file's tracks), the tracker without its motion model and recent-first cascade, and a 40-frame memory.

    python docs/scripts/tracking_scenes/evaluate.py SCENE_DIR PRED.json [--verbose]
"""
import sys
from collections import defaultdict
import numpy as np
from scipy.optimize import linear_sum_assignment
from dispose.pipeline.output import read_predictions
from dispose.solvers.tracking import Tracker, TrackingConfig

THRESH = 500.0


def match(pred_poses, pred_valid, gt, gt_ids):
    """pairs (pred index, gt id) with mean distance over pred's valid joints < THRESH."""
    if not len(pred_poses) or not len(gt):
        return [], np.zeros((len(pred_poses), len(gt)))
    d = np.linalg.norm(pred_poses[:, None] - gt[None], axis=-1)  # (P, K, J)
    w = pred_valid[:, None].astype(float)
    w = np.where(w.sum(-1, keepdims=True) > 0, w, 1.0)
    cost = (d * w).sum(-1) / w.sum(-1)
    r, c = linear_sum_assignment(np.where(cost < THRESH, cost, 1e9))
    return [(int(i), int(gt_ids[j])) for i, j in zip(r, c) if cost[i, j] < THRESH], cost


def score(preds, gt_poses, present, tracks, label, verbose=False):
    K = present.shape[1]
    per_gt = defaultdict(list)  # gt id -> [(frame, track)]
    per_track = defaultdict(lambda: {"frames": 0, "gts": defaultdict(int), "unmatched": 0})
    ghosts_det, missed, mpjpe = 0, 0, []
    for p, tr in zip(preds, tracks):
        f = p.frame
        ids = np.flatnonzero(present[f])
        m, cost = match(p.poses, p.valid, gt_poses[f, ids], ids)
        matched_pred = {i for i, _ in m}
        for i, g in m:
            per_gt[g].append((f, int(tr[i])))
            per_track[int(tr[i])]["gts"][g] += 1
            mpjpe.append(np.linalg.norm(p.poses[i] - gt_poses[f, g], axis=-1)[p.valid[i]].mean())
        for i in range(len(p.poses)):
            per_track[int(tr[i])]["frames"] += 1
            if i not in matched_pred:
                per_track[int(tr[i])]["unmatched"] += 1
                ghosts_det += 1
                if verbose:
                    print(f"    ghost det frame {f} track {tr[i]}: min dist to gt {cost[i].min() if cost.size else np.inf:.0f}")
        missed += len(ids) - len(m)
    switches, frag = 0, {}
    events = []
    for g in range(K):
        seq = per_gt.get(g, [])
        tr_set = []
        for (f0, t0), (f1, t1) in zip(seq, seq[1:]):
            if t1 != t0:
                switches += 1
                why = "after gap %d" % (f1 - f0) if f1 - f0 > 1 else "consecutive frames"
                events.append(f"gt{g}: track {t0}->{t1} at frame {f1} ({why})")
        for _, t in seq:
            if t not in tr_set:
                tr_set.append(t)
        frag[g] = tr_set
    jumps = {t: dict(v["gts"]) for t, v in per_track.items() if len(v["gts"]) > 1}
    ghost_tracks = [t for t, v in per_track.items() if not v["gts"]]
    n_gt_frames = int(present[[p.frame for p in preds]].sum())
    print(f"  [{label}] tracks={len(per_track)} true people={K} | id switches={switches} | tracks per person="
          f"{ {g: len(v) for g, v in frag.items()} } | tracks jumping between people={len(jumps)} {jumps if jumps else ''}"
          f"| ghost tracks={len(ghost_tracks)} (ghost detections {ghosts_det}) | missed {missed}/{n_gt_frames} "
          f"| MPJPE {np.mean(mpjpe):.0f} mm")
    for e in events:
        print("     ", e)
    return switches


def main():
    scene, path = sys.argv[1], sys.argv[2]
    verbose = "--verbose" in sys.argv
    gt = np.load(f"{scene}/gt.npz")
    preds = read_predictions(path)
    print(f"{path}: {len(preds)} frames")
    file_tracks = [p.track for p in preds]
    score(preds, gt["poses"], gt["present"].T, file_tracks, "file", verbose)
    # online API, frame by frame
    tr = Tracker()
    online = [tr.update(p.frame, p.poses, p.valid) for p in preds]
    same = all(np.array_equal(a, b) for a, b in zip(online, file_tracks))
    print(f"  online Tracker().update == file tracks: {same}")
    if not same:
        score(preds, gt["poses"], gt["present"].T, online, "online")
    # the tracker's first version (no motion model, no recent-first cascade), and a longer memory
    for cfg in [TrackingConfig(velocity_smoothing=0.0, recent_first=False), TrackingConfig(max_gap_frames=40)]:
        tr = Tracker(cfg)
        alt = [tr.update(p.frame, p.poses, p.valid) for p in preds]
        score(preds, gt["poses"], gt["present"].T, alt, f"online {cfg}")


if __name__ == "__main__":
    main()
