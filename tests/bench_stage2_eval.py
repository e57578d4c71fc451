"""Stage II evaluation and speed (not a test): plain DLT vs Stage II refinement from the same roots.

Usage: python tests/bench_stage2_eval.py [checkpoint] [--frames N] [--threads T] [--skip-shelf]

- synthetic: held-out scenes (SceneConfig seed 20260, random rigs, 5 views, 1-4 people);
- panoptic: 160906_band2 (not in the training pose bank), CMU0 cameras, simulated detections;
- shelf: real BODY25 test frames 300..600, PCP (zero-shot).

Per data set: (a) DLT of the detections under the oracle association (the simulator's
``person_ids``, evaluation only) vs (b) Stage II from that DLT's mid-hip roots; Stage II from
GT roots + N(0, s) per coordinate (s = 50, 100 mm); MvPose vs Stage II from MvPose's roots.
Speed: Stage II forward per frame at Shelf scale (5 views, real detections, mvpose roots).
"""
import argparse
import statistics
import time

import numpy as np
import torch

from dispose.data.panoptic import load_panoptic
from dispose.data.paths import default_data_root
from dispose.data.shelf import load_shelf_campus
from dispose.data.synthetic import SceneConfig, generate_frames, simulate_detections
from dispose.pipeline.methods import impute_missing_joints, make_method
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.run import score_panoptic15, score_pcp
from dispose.regression.model import make_stage2_refiner
from dispose.solvers.association import Association
from dispose.solvers.pose_triangulation import triangulate_people

EVAL_SEED = 20260


def oracle_association(frame) -> Association:
    """Edges from the simulator's person ids (evaluation only)."""
    P = frame.gt.num_people
    edges = np.full((P, frame.num_views), -1, dtype=np.int64)
    for v, det in enumerate(frame.views):
        for n, pid in enumerate(det.person_ids):
            if pid >= 0:
                edges[pid, v] = n
    keep = (edges >= 0).sum(1) >= 2
    return Association(torch.from_numpy(edges[keep]), torch.ones(int(keep.sum()), dtype=torch.float64), "oracle")


def dlt_prediction(frame, assoc) -> FramePrediction:
    tri = triangulate_people(frame.cameras, frame.views, assoc)
    ok = tri.valid.any(1)
    poses = impute_missing_joints(tri.poses[ok], tri.valid[ok]) if ok.any() else np.zeros((0, 15, 3))
    return FramePrediction(frame.index, poses, np.ones(int(ok.sum())), tri.valid[ok], assoc.edges.numpy()[ok])


def stage2_prediction(refiner, frame, roots_like, base: FramePrediction | None = None) -> FramePrediction:
    out = refiner(frame, roots_like)
    face = dict(face=base.face, face_valid=base.face_valid) if base is not None and base.face is not None else {}
    return FramePrediction(frame.index, out.poses, out.scores, np.ones(out.valid.shape, bool), **face)


def gt_roots(frame, sigma: float, rng) -> np.ndarray:
    r = frame.gt.poses[:, 2][frame.gt.visible[:, 2]]
    return r + rng.normal(0.0, sigma, size=r.shape)


def row(name, s) -> str:
    p = s.pose
    return (f"| {name} | {p.mpjpe:.1f} | {100 * p.ap[25]:.1f} | {100 * p.ap[50]:.1f} | {100 * p.ap[100]:.1f} | "
            f"{100 * p.map:.1f} |")


def evaluate_panoptic15(title, frames, refiner) -> None:
    rng = np.random.default_rng(0)
    mv = make_method("mvpose")
    runs = {"(a) DLT, oracle association": [], "(b) Stage II, roots = (a) mid-hip": [],
            "Stage II, GT roots + 50 mm": [], "Stage II, GT roots + 100 mm": [],
            "MvPose (training-free)": [], "Stage II, MvPose roots": []}
    for f in frames:
        dlt = dlt_prediction(f, oracle_association(f))
        runs["(a) DLT, oracle association"].append(dlt)
        runs["(b) Stage II, roots = (a) mid-hip"].append(stage2_prediction(refiner, f, dlt))
        runs["Stage II, GT roots + 50 mm"].append(stage2_prediction(refiner, f, gt_roots(f, 50.0, rng)))
        runs["Stage II, GT roots + 100 mm"].append(stage2_prediction(refiner, f, gt_roots(f, 100.0, rng)))
        m = mv(f)
        runs["MvPose (training-free)"].append(m)
        runs["Stage II, MvPose roots"].append(stage2_prediction(refiner, f, m))
    print(f"\n### {title} ({len(frames)} frames)\n\n| method | MPJPE mm | AP25 | AP50 | AP100 | mAP |\n|---|---|---|---|---|---|")
    for name, preds in runs.items():
        print(row(name, score_panoptic15(frames, preds)))


def evaluate_shelf(frames, refiner) -> None:
    mv = make_method("mvpose")
    base = [mv(f) for f in frames]
    refined = [stage2_prediction(refiner, f, b, base=b) for f, b in zip(frames, base)]
    print(f"\n### Shelf, real BODY25, test frames ({len(frames)}), PCP %\n\n| method | A1 | A2 | A3 | avg | head conv. |\n|---|---|---|---|---|---|")
    for name, preds in (("MvPose", base), ("Stage II, MvPose roots (face from MvPose)", refined)):
        both = score_pcp(frames, preds, "shelf")
        for conv in ("voxelpose", "dispose_release"):
            r = getattr(both, conv)
            a = [100 * r.actor_pcp.get(i, float("nan")) for i in range(3)]
            print(f"| {name} | {a[0]:.1f} | {a[1]:.1f} | {a[2]:.1f} | {100 * r.average:.1f} | {conv} |")


def speed(frames, refiner, threads: int, people: int = 4) -> None:
    """Median / min refiner time per frame with ``people`` roots (MvPose roots, padded by shifted copies)."""
    torch.set_num_threads(threads)
    refiner.threads = threads
    mv = make_method("mvpose")
    cases = []
    for f in frames[:20]:
        roots = mv(f).poses[:, 2]
        while 0 < len(roots) < people:
            roots = np.concatenate([roots, roots[: people - len(roots)] + [500.0, 0.0, 0.0]])
        if len(roots):
            cases.append((f, roots[:people]))
    times = []
    for rep in range(3):
        for f, roots in cases:
            t0 = time.perf_counter()
            refiner(f, roots)
            times.append(time.perf_counter() - t0)
    t = times[len(cases):]
    print(f"speed threads={threads}: Stage II per frame (5 views, {people} people): "
          f"median {1e3 * statistics.median(t):.1f} ms, min {1e3 * min(t):.1f} ms over {len(t)} calls")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", nargs="?", default=None)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--skip-shelf", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    refiner = make_stage2_refiner(args.checkpoint, threads=args.threads)
    root = default_data_root()
    synth = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, rig="random", rig_per_frame=True,
                                        seed=EVAL_SEED), args.frames)
    evaluate_panoptic15("Synthetic held-out scenes, 5 views", synth, refiner)
    pan = simulate_detections(load_panoptic(root / "panoptic" / "160906_band2", setup="CMU0"), seed=EVAL_SEED)
    evaluate_panoptic15("Panoptic 160906_band2, CMU0, simulated detections", pan, refiner)
    if not args.skip_shelf:
        shelf = load_shelf_campus(root / "shelf", "shelf", "test", detections="body25")
        evaluate_shelf(shelf, refiner)
        for th in (1, 2):
            speed(shelf[:60], refiner, th)


if __name__ == "__main__":
    main()
