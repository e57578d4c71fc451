"""Could bone lengths re-identify a person after a long gap? Measured on Shelf's real test frames.

Each predicted person within 300 mm (mid-hip) of a ground-truth actor is that actor; its signature is the
lengths of the 13 limbs of Panoptic-15 between triangulated joints (mm). For windows of W consecutive
person-frames of an actor, the median signature is assigned to the nearest actor signature (mean absolute
difference over the limbs both measured), the actors' signatures taken as the median over all their
person-frames outside the window (leave-window-out: the best case of a gallery built from the same
recording). Prints the per-actor median limb lengths and their spread, and per window length the accuracy and
the median distances to the own and the nearest other signature
(docs/results.md, "Tracks across frames").

    python docs/scripts/bone_length_reid.py [METHOD]   (default mvpose; ~1 min)
"""
from __future__ import annotations

import sys
import warnings

import numpy as np

from dispose.cli.datasets import load_dataset_frames
from dispose.data.skeletons import PANOPTIC15
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import run_spec

MATCH_MM = 300.0  # a prediction's mid-hip this close to an actor's is that actor
SHELF14_HIPS = (2, 3)  # r_hip, l_hip in the Shelf-14 ground truth
WINDOWS = (1, 5, 15, 30)
LIMBS = tuple(limb for limb in PANOPTIC15.limbs if 1 not in limb)  # the nose's "limb" is not a bone
MID_HIP = PANOPTIC15.joints.index("mid_hip")


def signatures(frames, preds):
    """(actor ids (R,), frame indices (R,), limb lengths (R, L) mm with NaN where a joint is missing)."""
    ids, index, lengths = [], [], []
    for frame, pred in zip(frames, preds):
        if frame.gt is None or not frame.gt.num_people:
            continue
        hips = frame.gt.poses[:, list(SHELF14_HIPS)].mean(axis=1)
        for pose, valid in zip(pred.poses, pred.valid):
            d = np.linalg.norm(hips - pose[MID_HIP], axis=1)
            k = int(np.argmin(d))
            if d[k] > MATCH_MM:
                continue
            ids.append(int(frame.gt.ids[k]))
            index.append(frame.index)
            lengths.append([np.linalg.norm(pose[a] - pose[b]) if valid[a] and valid[b] else np.nan for a, b in LIMBS])
    return np.array(ids), np.array(index), np.array(lengths)


def accuracy(ids, lengths, window: int) -> tuple[float, int, float, float]:
    """Share of probes assigned to their own actor, the number of probes, and the median distance (mm) of
    a probe to its own actor's signature and to the nearest other actor's."""
    correct = total = 0
    own, other = [], []
    for actor in np.unique(ids):
        rows = np.flatnonzero(ids == actor)  # in frame order
        for s in range(0, len(rows) - window + 1, window):
            held = rows[s:s + window]
            probe = np.nanmedian(lengths[held], axis=0)
            rest = np.ones(len(ids), bool)
            rest[held] = False
            gallery = {a: np.nanmedian(lengths[rest & (ids == a)], axis=0) for a in np.unique(ids[rest])}
            dist = {a: np.nanmean(np.abs(probe - g)) for a, g in gallery.items()}
            correct += min(dist, key=dist.get) == actor
            total += 1
            own.append(dist[actor])
            other.append(min(d for a, d in dist.items() if a != actor))
    return correct / total, total, float(np.median(own)), float(np.median(other))


def main() -> None:
    warnings.filterwarnings("ignore")
    method = sys.argv[1] if len(sys.argv) > 1 else "mvpose"
    frames, _ = load_dataset_frames("shelf", None, None, None)
    preds, _ = run_spec(MethodSpec(method, PipelineConfig()), frames, progress=False)
    ids, _, lengths = signatures(frames, preds)
    names = [f"{PANOPTIC15.joints[a]}-{PANOPTIC15.joints[b]}" for a, b in LIMBS]
    print(f"{method}: {len(ids)} person-frames; limbs: {', '.join(names)}")
    for actor in np.unique(ids):
        m = lengths[ids == actor]
        med = np.nanmedian(m, axis=0)
        spread = np.nanmedian(np.abs(m - med), axis=0)
        print(f"actor {actor} ({len(m)} frames): median mm {np.round(med).astype(int).tolist()}, "
              f"median abs deviation {np.round(spread).astype(int).tolist()}")
    for window in WINDOWS:
        acc, n, own, other = accuracy(ids, lengths, window)
        print(f"window {window}: {100 * acc:.1f} % of {n} probes assigned to their own actor; median distance "
              f"{own:.1f} mm to their own signature, {other:.1f} mm to the nearest other actor's")


if __name__ == "__main__":
    main()
