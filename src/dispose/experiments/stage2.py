"""Stage II and full-pipeline evaluation: the experiments of docs/results.md "Stage II and the full pipeline".

Driver: ``python -m dispose.experiments.stage2 <experiment> [options]`` with experiments

- ``train-shelf``: train Stage II self-supervised on SIMULATED detections of Shelf *training-frame*
  poses (Shelf GT of frames 0-299 and 601-3199, converted to Panoptic-15 by the approximate
  :func:`shelf14_to_panoptic15`, seen by the real Shelf cameras, detections from the scene
  generator's noise model). Training reads only the simulated detections and cameras; its
  pseudo-labels come from the training-free solver (:mod:`dispose.training.stage2`), no 3D label
  reaches a loss. The 3D poses only drive the detection simulator.
- ``shelf``: Shelf test frames 300..600, real BODY25 detections; PCP (both head conventions)
  and Recall@500 of the training-free solvers, ``solver+stage2`` and ``dispose``.
- ``synthetic`` / ``panoptic``: AP25..150, mAP, Recall@500, MPJPE on held-out synthetic scenes
  and on Panoptic 160906_band2 (CMU0, simulated detections).
- ``cameras``: Stage II on Panoptic 160906_band2 with other camera setups (CMU0(3..7), CMU1..4).
- ``ablation``: Stage II's decoder vs direct triangulation of the same association, and Stage II
  started from ground-truth roots with N(0, sigma) noise (sigma 0, 50, 100 mm).

Ground truth is read to *score* and, where a row says so, to build reference inputs (oracle
association, ground-truth roots; :mod:`dispose.evaluation.stage2_eval`); no method row reads it.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np

from dispose.data.frames import Frame

from dispose.evaluation.stage2_eval import (CAMERA_SETUPS, EVAL_SEED, ROOT_NOISE_MM, GtSlots, gt_root_slots,
                                            panoptic_eval_frames, shelf_test_frames, shelf_training_pose_frames,
                                            synthetic_eval_frames)
from dispose.training.stage2 import train_stage2


def train_on_shelf_poses(out_dir: str | Path, data_dir: str | Path, steps: int = 1000, seed: int = 0) -> Path:
    """Train Stage II (shipped ``fast()`` config, pseudo-labels) on :func:`shelf_training_pose_frames`."""
    frames = shelf_training_pose_frames(data_dir, seed=seed)
    train_stage2(out_dir, steps=steps, seed=seed, progress=False, frames=frames)
    return Path(out_dir)


def gt_root_method(refiner, sigma_mm: float, seed: int = EVAL_SEED, with_edges: bool = True):
    """``Frame -> FramePrediction``: Stage II from noisy GT roots (an evaluation reference, reads GT)."""
    from dispose.pipeline.output import FramePrediction

    def predict(frame: Frame) -> FramePrediction:
        slots = gt_root_slots(frame, sigma_mm, np.random.default_rng([seed, frame.index]), with_edges)
        ok = np.isfinite(slots.roots).all(-1)
        if not ok.any():
            return FramePrediction.empty(frame.index)
        out = refiner(frame, GtSlots(slots.roots[ok], slots.edges[ok], slots.scores[ok]))
        # no edges in the prediction: the association is the GT one, not something to score
        return FramePrediction(frame.index, out.poses, out.scores, out.valid, None)
    return predict


# ----------------------------------------------------------------------------- methods and scoring

class Row(NamedTuple):
    """One table row: label and the method (``Frame -> FramePrediction``)."""

    label: str
    method: Callable


def _refiner(checkpoint):
    from dispose.regression.refiner import make_stage2_refiner
    return make_stage2_refiner(checkpoint, threads=1)


def standard_rows(stage2_checkpoint=None, tag: str = "shipped", oracle: bool = True,
                  dispose: bool = True) -> list[Row]:
    """Training-free solvers, Stage II on top of each, the oracle reference (+ Stage II) and ``dispose``."""
    from dispose.pipeline.learned import make_learned_method
    from dispose.pipeline.methods import PipelineConfig, make_method
    from dispose.pipeline.refine import with_stage2
    cfg = PipelineConfig()
    ref = _refiner(stage2_checkpoint)
    rows = []
    if oracle:
        orc = make_method("oracle", cfg)
        rows += [Row("oracle assoc. + plain DLT (reference, reads GT)", orc),
                 Row(f"oracle assoc. + Stage II [{tag}] (reference, reads GT)", with_stage2(orc, ref))]
    for s in ("mvpose", "compose"):
        base = make_method(s, cfg)
        rows += [Row(f"{s} (training-free)", base), Row(f"{s}+stage2 [{tag}]", with_stage2(base, ref))]
    if dispose:
        if tag == "shipped":
            rows.append(Row("dispose-stage1 (shipped Stage I assoc. + training-free triangulation)",
                            make_learned_method("dispose-stage1", cfg, None)))
        rows.append(Row(f"dispose (shipped Stage I + Stage II [{tag}])",
                        make_learned_method("dispose", cfg, None, stage2_checkpoint)))
    return rows


class Scored(NamedTuple):
    label: str
    ms_per_frame: float
    scores: object  # Panoptic15Scores or PcpBothResult


def run_rows(rows: Sequence[Row], frames: Sequence[Frame], shelf: bool = False) -> list[Scored]:
    """Run and score every row (PCP for Shelf, Panoptic-15 AP/MPJPE otherwise)."""
    from dispose.pipeline.run import score_panoptic15, score_pcp
    out = []
    for row in rows:
        t0 = time.perf_counter()
        preds = [row.method(f) for f in frames]
        ms = 1e3 * (time.perf_counter() - t0) / max(len(frames), 1)
        out.append(Scored(row.label, ms, score_pcp(frames, preds, "shelf") if shelf else score_panoptic15(frames, preds)))
        print(f"  done {row.label} ({ms:.0f} ms/frame)", flush=True)
    return out


AP_THRESHOLDS = (25, 50, 75, 100, 125, 150)


def pose_table(results: Sequence[Scored]) -> str:
    """Markdown: AP25..150, mAP, Recall@500 (%), MPJPE (mm)."""
    head = "| method | " + " | ".join(f"AP{t}" for t in AP_THRESHOLDS) + " | mAP | Recall@500 | MPJPE mm |"
    lines = [head, "|---" * (len(AP_THRESHOLDS) + 4) + "|"]
    for r in results:
        p = r.scores.pose
        aps = " | ".join(f"{100 * p.ap[float(t)]:.1f}" for t in AP_THRESHOLDS)
        lines.append(f"| {r.label} | {aps} | {100 * p.map:.1f} | {100 * p.recall500:.1f} | {p.mpjpe:.1f} |")
    return "\n".join(lines)


def pcp_table(results: Sequence[Scored], convention: str) -> str:
    """Markdown: PCP of actors 1-3, their average (two decimals), actor 4, Recall@500, ms/frame."""
    lines = ["| method | Act 1 | Act 2 | Act 3 | Avg. | Act 4 | Recall@500 | ms/frame |", "|---" * 8 + "|"]
    for r in results:
        res = getattr(r.scores, convention)
        a = [100 * res.actor_pcp.get(i, float("nan")) for i in range(4)]
        lines.append(f"| {r.label} | {a[0]:.1f} | {a[1]:.1f} | {a[2]:.1f} | **{100 * res.average:.2f}** | {a[3]:.1f} "
                     f"| {100 * res.recall500:.1f} | {r.ms_per_frame:.0f} |")
    return "\n".join(lines)


def to_json(results: Sequence[Scored]) -> dict:
    out = {}
    for r in results:
        s = r.scores
        if hasattr(s, "voxelpose"):
            out[r.label] = {"ms_per_frame": r.ms_per_frame, "voxelpose": s.voxelpose.to_json_dict(),
                            "dispose_release": s.dispose_release.to_json_dict()}
        else:
            out[r.label] = {"ms_per_frame": r.ms_per_frame, "pose": s.pose.to_json_dict()}
    return out


# ----------------------------------------------------------------------------- experiments

def experiment_shelf(data_root: Path, shelf_checkpoint: str | None) -> tuple[str, dict]:
    rows = standard_rows(None, "shipped", oracle=False)
    if shelf_checkpoint:
        extra = standard_rows(shelf_checkpoint, "Shelf-sim", oracle=False)
        rows += [r for r in extra if "stage2" in r.label or r.label.startswith("dispose (")]
    res = run_rows(rows, shelf_test_frames(data_root), shelf=True)
    text = "\n\n".join(f"PCP %, head convention `{c}`\n\n{pcp_table(res, c)}" for c in ("voxelpose", "dispose_release"))
    return text, to_json(res)


def experiment_pose(frames: Sequence[Frame], checkpoints: dict) -> tuple[str, dict]:
    rows = []
    for i, (tag, ckpt) in enumerate(checkpoints.items()):
        new = standard_rows(ckpt, tag, dispose=True)
        rows += new if i == 0 else [r for r in new if "Stage II" in r.label or "stage2" in r.label]
    res = run_rows(rows, frames)
    return pose_table(res), to_json(res)


def experiment_cameras(data_root: Path, checkpoint: str | None, tag: str) -> tuple[str, dict]:
    from dispose.pipeline.methods import PipelineConfig, make_method
    from dispose.pipeline.refine import with_stage2
    ref, cfg = _refiner(checkpoint), PipelineConfig()
    orc, mvp = make_method("oracle", cfg), make_method("mvpose", cfg)
    rows = [Row("oracle assoc. + plain DLT (reference)", orc), Row(f"oracle assoc. + Stage II [{tag}]", with_stage2(orc, ref)),
            Row("mvpose (training-free)", mvp), Row(f"mvpose+stage2 [{tag}]", with_stage2(mvp, ref))]
    lines = ["| setup | views | method | AP25 | AP50 | mAP | Recall@500 | MPJPE mm |", "|---" * 8 + "|"]
    js = {}
    for setup in CAMERA_SETUPS:
        frames = panoptic_eval_frames(data_root, setup)
        res = run_rows(rows, frames)
        js[setup] = to_json(res)
        for r in res:
            p = r.scores.pose
            lines.append(f"| {setup} | {frames[0].num_views} | {r.label} | {100 * p.ap[25.0]:.1f} | "
                         f"{100 * p.ap[50.0]:.1f} | {100 * p.map:.1f} | {100 * p.recall500:.1f} | {p.mpjpe:.1f} |")
    return "\n".join(lines), js


def experiment_ablation(frames: Sequence[Frame], checkpoint: str | None, tag: str) -> tuple[str, dict]:
    from dispose.evaluation.oracle import oracle_association
    from dispose.pipeline.methods import PipelineConfig
    from dispose.pipeline.output import FramePrediction, impute_missing_joints
    from dispose.pipeline.refine import with_stage2
    from dispose.solvers.pose_triangulation import triangulate_people
    ref, cfg = _refiner(checkpoint), PipelineConfig()

    def dlt(frame: Frame) -> FramePrediction:  # plain weighted DLT of the oracle association, with dropout
        assoc = oracle_association(frame, cfg.oracle)
        tri = triangulate_people(frame.cameras, frame.views, assoc, cfg.triangulation)
        ok = tri.valid.any(1)
        poses = impute_missing_joints(tri.poses[ok], tri.valid[ok]) if ok.any() else np.zeros((0, 15, 3))
        return FramePrediction(frame.index, poses, np.ones(int(ok.sum())), tri.valid[ok], assoc.edges.numpy()[ok])

    rows = [Row("oracle assoc.: direct weighted DLT of the associated detections (worst-view dropout)", dlt),
            Row(f"oracle assoc.: Stage II decoder [{tag}] from that DLT", with_stage2(dlt, ref))]
    for s in ROOT_NOISE_MM:
        rows.append(Row(f"Stage II [{tag}] from GT roots + N(0, {s:.0f} mm), GT-identity anchors", gt_root_method(ref, s)))
    rows.append(Row(f"Stage II [{tag}] from GT roots, no anchors (heatmap path only)", gt_root_method(ref, 0.0, with_edges=False)))
    res = run_rows(rows, frames)
    return pose_table(res), to_json(res)


def main(argv: Sequence[str] | None = None) -> int:
    from dispose.data.paths import default_data_root
    ap = argparse.ArgumentParser(prog="python -m dispose.experiments.stage2", description=__doc__.split("\n")[0])
    ap.add_argument("experiment", choices=("train-shelf", "shelf", "synthetic", "panoptic", "cameras", "ablation"))
    ap.add_argument("--shelf-checkpoint", default=None, help="Stage II trained by `train-shelf` (a run folder)")
    ap.add_argument("--checkpoint", default=None, help="Stage II checkpoint for cameras/ablation (default shipped)")
    ap.add_argument("--frames", type=int, default=60, help="synthetic frames")
    ap.add_argument("--steps", type=int, default=1000, help="train-shelf steps")
    ap.add_argument("--out", default="runs/stage2_shelfsim", help="train-shelf run folder")
    ap.add_argument("--json", default=None, help="write every number to this JSON file")
    args = ap.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    root = default_data_root()
    if args.experiment == "train-shelf":
        print(train_on_shelf_poses(args.out, root / "shelf", steps=args.steps))
        return 0
    tag = "shipped" if args.checkpoint is None else Path(args.checkpoint).name
    ckpts = {"shipped": None, **({"Shelf-sim": args.shelf_checkpoint} if args.shelf_checkpoint else {})}
    if args.experiment == "shelf":
        text, js = experiment_shelf(root, args.shelf_checkpoint)
    elif args.experiment == "synthetic":
        text, js = experiment_pose(synthetic_eval_frames(args.frames), ckpts)
    elif args.experiment == "panoptic":
        text, js = experiment_pose(panoptic_eval_frames(root), ckpts)
    elif args.experiment == "cameras":
        text, js = experiment_cameras(root, args.checkpoint, tag)
    else:
        parts = {"synthetic held-out": synthetic_eval_frames(args.frames), "panoptic CMU0": panoptic_eval_frames(root)}
        done = {name: experiment_ablation(fr, args.checkpoint, tag) for name, fr in parts.items()}
        text = "\n\n".join(f"{name} ({len(parts[name])} frames)\n\n{t}" for name, (t, _) in done.items())
        js = {name: j for name, (_, j) in done.items()}
    print("\n" + text)
    if args.json:
        Path(args.json).write_text(json.dumps(js, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
