"""Stage II evaluation and speed (not a test): DLT vs the training-free pipeline vs Stage II, same association.

Usage: python tests/bench_stage2_eval.py [checkpoint] [--frames N] [--threads T] [--skip-shelf]

- synthetic: held-out scenes (SceneConfig seed 20260, random rigs, 5 views, 1-4 people, default
  detection noise model);
- panoptic: 160906_band2 (not in the training pose bank), CMU0 cameras, simulated detections;
- shelf: real BODY25 test frames 300..600, PCP (zero-shot).

Per data set and association (the simulator's ``person_ids`` = "oracle", evaluation only; MvPose):
(a) weighted DLT of the associated detections with worst-view dropout
(``triangulate_people``, missing joints imputed from the mean pose); (b) the training-free
pipeline's output for that association (``poses_from_association``: outlier views, anatomy repair,
single-view completion); (c) Stage II refinement anchored on the detections of (b)'s association
(roots, edges and fallback poses from (b)); (c') the same from (a).
Speed: the refiner per frame at Shelf scale (5 views, 4 people, real detections, MvPose edges).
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
from dispose.pipeline.methods import PipelineConfig, poses_from_association
from dispose.pipeline.output import impute_missing_joints
from dispose.pipeline.output import FramePrediction
from dispose.pipeline.run import score_panoptic15, score_pcp
from dispose.regression.refiner import make_stage2_refiner
from dispose.assignment.types import Association
from dispose.solvers.mvpose import solve_mvpose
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


def mvpose_association(frame) -> Association:
    return solve_mvpose(frame.cameras, frame.views)


def dlt_prediction(frame, assoc) -> FramePrediction:
    tri = triangulate_people(frame.cameras, frame.views, assoc)
    ok = tri.valid.any(1)
    poses = impute_missing_joints(tri.poses[ok], tri.valid[ok]) if ok.any() else np.zeros((0, 15, 3))
    return FramePrediction(frame.index, poses, np.ones(int(ok.sum())), tri.valid[ok], assoc.edges.numpy()[ok])


def pipeline_prediction(frame, assoc) -> FramePrediction:
    return poses_from_association(frame.cameras, frame.views, assoc, PipelineConfig(), frame.index)


def stage2_prediction(refiner, frame, base: FramePrediction) -> FramePrediction:
    out = refiner(frame, base)
    face = dict(face=base.face, face_valid=base.face_valid) if base.face is not None else {}
    return FramePrediction(frame.index, out.poses, out.scores, np.ones(out.valid.shape, bool), **face)


def row(name, s) -> str:
    p = s.pose
    return (f"| {name} | {p.mpjpe:.1f} | {100 * p.ap[25]:.1f} | {100 * p.ap[50]:.1f} | {100 * p.ap[100]:.1f} | "
            f"{100 * p.map:.1f} |")


def evaluate_panoptic15(title, frames, refiner) -> None:
    runs: dict[str, list] = {}
    for assoc_name, associate in (("oracle", oracle_association), ("MvPose", mvpose_association)):
        for f in frames:
            assoc = associate(f)
            dlt, pipe = dlt_prediction(f, assoc), pipeline_prediction(f, assoc)
            for name, pred in ((f"(a) DLT, {assoc_name} assoc.", dlt),
                               (f"(b) training-free pipeline, {assoc_name} assoc.", pipe),
                               (f"(c) Stage II from (b), {assoc_name} assoc.", stage2_prediction(refiner, f, pipe)),
                               (f"(c') Stage II from (a), {assoc_name} assoc.", stage2_prediction(refiner, f, dlt))):
                runs.setdefault(name, []).append(pred)
    print(f"\n### {title} ({len(frames)} frames)\n\n| method | MPJPE mm | AP25 | AP50 | AP100 | mAP |\n"
          "|---|---|---|---|---|---|")
    for name, preds in runs.items():
        print(row(name, score_panoptic15(frames, preds)))


def evaluate_shelf(frames, refiner) -> None:
    base = [pipeline_prediction(f, mvpose_association(f)) for f in frames]
    refined = [stage2_prediction(refiner, f, b) for f, b in zip(frames, base)]
    print(f"\n### Shelf, real BODY25, test frames ({len(frames)}), PCP %\n\n"
          "| method | A1 | A2 | A3 | avg | head conv. |\n|---|---|---|---|---|---|")
    for name, preds in (("(b) MvPose pipeline", base), ("(c) Stage II from (b) (face from (b))", refined)):
        both = score_pcp(frames, preds, "shelf")
        for conv in ("voxelpose", "dispose_release"):
            r = getattr(both, conv)
            a = [100 * r.actor_pcp.get(i, float("nan")) for i in range(3)]
            print(f"| {name} | {a[0]:.1f} | {a[1]:.1f} | {a[2]:.1f} | {100 * r.average:.1f} | {conv} |")


def speed(frames, refiner, threads: int, people: int = 4) -> None:
    """Median / min refiner time per frame with ``people`` slots (MvPose pipeline output, padded by copies)."""
    torch.set_num_threads(threads)
    refiner.threads = threads
    cases = []
    for f in frames[:20]:
        b = pipeline_prediction(f, mvpose_association(f))
        if b.poses.shape[0] == 0:
            continue
        idx = np.resize(np.arange(b.poses.shape[0]), people)  # repeat people to get exactly `people` slots
        cases.append((f, FramePrediction(f.index, b.poses[idx], b.scores[idx], b.valid[idx], b.edges[idx])))
    times = []
    for _ in range(3):
        for f, b in cases:
            t0 = time.perf_counter()
            refiner(f, b)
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
    ap.add_argument("--speed-only", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    refiner = make_stage2_refiner(args.checkpoint, threads=args.threads)
    root = default_data_root()
    if not args.speed_only:
        synth = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, rig="random", rig_per_frame=True,
                                            seed=EVAL_SEED), args.frames)
        evaluate_panoptic15("Synthetic held-out scenes, 5 views", synth, refiner)
        pan = simulate_detections(load_panoptic(root / "panoptic" / "160906_band2", setup="CMU0"), seed=EVAL_SEED)
        evaluate_panoptic15("Panoptic 160906_band2, CMU0, simulated detections", pan[: args.frames], refiner)
    if not args.skip_shelf:
        shelf = load_shelf_campus(root / "shelf", "shelf", "test", detections="body25")
        if not args.speed_only:
            evaluate_shelf(shelf, refiner)
        for th in (1, 2):
            speed(shelf[:60], refiner, th)


if __name__ == "__main__":
    main()
