"""``python -m dispose.experiments.stage1 EXPERIMENT``: the Stage I evaluation tables (docs/results.md).

Experiments:
  shelf     real BODY25 detections, Stage I vs mvpose / compose: roots, association, PCP.
  panoptic  real Panoptic geometry + GT, simulated detections, per camera rig (``--rigs``).
  ablation  synthetic 5-view scenes: projected vs unconstrained diffusion vs direct regression.
  grid      synthetic 5-view scenes: Sinkhorn iterations x DDIM steps.

This driver runs methods (pipeline layer), so it imports the pipeline lazily, inside the
experiment functions; the reusable scoring lives in :mod:`dispose.evaluation.stage1_eval`.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from dispose.data.frames import Frame
from dispose.evaluation.stage1_eval import (FrameResult, associate_variant, real_edges, score_roots_and_association,
                                            stage1_frame_result, with_sampling)
from dispose.evaluation.tables import _fmt, render_table

ROOT_T = (25, 50, 75, 100, 125, 150)
GENERALIZATION_RIGS = ("CMU0(3)", "CMU0(4)", "CMU0(6)", "CMU0(7)", "CMU1", "CMU2", "CMU3", "CMU4", "HD31")
ALL_HD = "HD31"  # ours: every HD camera of the calibration (read with neither setup nor cameras)
PANOPTIC_SEQUENCES = ("160906_band1", "160906_band2", "160422_ultimatum1")


@dataclass
class Row:
    """One table row: a label, the scores and extras (PCP, ms/frame)."""

    label: str
    scores: object
    pcp_std: float | None = None
    pcp_rel: float | None = None
    ms: float | None = None


def _row_cells(r: Row) -> list[str]:
    root, a, b = r.scores.root, r.scores.association, r.scores.association_annotated
    return ([r.label] + [_fmt(root.ap.get(t), 1, 100) for t in ROOT_T] +
            [_fmt(root.map, 1, 100), _fmt(root.recall500, 1, 100), _fmt(root.mde, 1),
             _fmt(a.correct_edge_rate, 1, 100), _fmt(a.frame_error_rate, 1, 100), str(a.num_edges),
             _fmt(b.correct_edge_rate, 1, 100), _fmt(b.frame_error_rate, 1, 100), str(b.num_edges),
             _fmt(r.pcp_std, 1, 100), _fmt(r.pcp_rel, 1, 100), _fmt(r.ms, 1)])


def root_table(rows: Sequence[Row]) -> str:
    header = (["method / roots"] + [f"AP{t}" for t in ROOT_T] +
              ["mAP", "Recall@500", "MDE mm", "correct edges %", "frames w/ error %", "edges",
               "annotated: correct %", "annotated: frames w/ error %", "annotated edges",
               "PCP std", "PCP release", "ms/frame"])
    return render_table(header, [_row_cells(r) for r in rows])


def _pose_results(preds) -> list[FrameResult]:
    return [FrameResult(p.poses[:, 2].reshape(-1, 3), np.asarray(p.scores, np.float64).reshape(-1),
                        np.zeros((0, 1), np.int64)) for p in preds]


def _with_edges(results: list[FrameResult], edges: list[np.ndarray]) -> list[FrameResult]:
    return [FrameResult(r.roots, r.scores, e) for r, e in zip(results, edges)]


def run_solver(name: str, frames: Sequence[Frame]):
    """(raw associations, predictions, ms/frame) of a training-free solver + the shared pipeline."""
    from dispose.pipeline.methods import PipelineConfig, make_solver, poses_from_association
    from dispose.threads import torch_threads
    cfg = PipelineConfig()
    solve = make_solver(name, cfg)
    assocs, preds = [], []
    t0 = time.perf_counter()
    with torch_threads(cfg.torch_threads):
        for f in frames:
            a = solve(f.cameras, f.views)
            assocs.append(a)
            preds.append(poses_from_association(f.cameras, f.views, a, cfg, f.index))
    return assocs, preds, 1000 * (time.perf_counter() - t0) / max(len(frames), 1)


def run_stage1(model, frames: Sequence[Frame], with_poses: bool = True):
    """(Stage I outputs, predictions or None, ms/frame of Stage I + triangulation)."""
    from dispose.pipeline.methods import PipelineConfig, poses_from_association
    cfg = PipelineConfig()
    t0 = time.perf_counter()
    outs = model.associate(list(frames), batch_size=32)
    preds = [poses_from_association(f.cameras, f.views, o.association, cfg, f.index)
             for f, o in zip(frames, outs)] if with_poses else None
    return outs, preds, 1000 * (time.perf_counter() - t0) / max(len(frames), 1)


def _pcp(frames, preds, dataset) -> tuple[float, float]:
    from dispose.pipeline.run import score_pcp
    both = score_pcp(frames, preds, dataset)
    return both.voxelpose.average, both.dispose_release.average


def _method_rows(frames, model, solvers: Sequence[str], pcp_dataset: str | None, stage1_label: str) -> list[Row]:
    rows = []
    if model is not None:
        outs, preds, ms = run_stage1(model, frames)
        s1 = [stage1_frame_result(o) for o in outs]
        edges = [r.edges for r in s1]
        pcp = _pcp(frames, preds, pcp_dataset) if pcp_dataset else (None, None)
        rows.append(Row(f"{stage1_label}: Stage I decoded roots", score_roots_and_association(frames, s1), *pcp, ms))
        rows.append(Row(f"{stage1_label}: mid-hip of triangulated pose",
                        score_roots_and_association(frames, _with_edges(_pose_results(preds), edges)), *pcp, ms))
    for name in solvers:
        assocs, preds, ms = run_solver(name, frames)
        pcp = _pcp(frames, preds, pcp_dataset) if pcp_dataset else (None, None)
        res = _with_edges(_pose_results(preds), [real_edges(a) for a in assocs])
        rows.append(Row(f"{name}: mid-hip of triangulated pose", score_roots_and_association(frames, res), *pcp, ms))
    return rows


def _load_model(checkpoint):
    from dispose.pipeline.learned import load_stage1
    return load_stage1(checkpoint)


def _json_rows(rows: Sequence[Row]) -> list[dict]:
    return [{"label": r.label, "root": r.scores.root.to_json_dict(), "association": r.scores.association.to_json_dict(),
             "association_annotated": r.scores.association_annotated.to_json_dict(),
             "id_source": r.scores.id_source, "pcp_voxelpose": r.pcp_std, "pcp_release": r.pcp_rel,
             "ms_per_frame": r.ms} for r in rows]


def exp_shelf(args) -> dict:
    from dispose.cli.datasets import load_dataset_frames
    frames, _ = load_dataset_frames("shelf", args.data, None, None, split="test")
    rows = _method_rows(frames, _load_model(args.checkpoint), ("mvpose", "compose"), "shelf", "dispose-stage1")
    print(f"Shelf test, {len(frames)} frames; detection ids: {rows[0].scores.id_source}")
    print(root_table(rows))
    return {"frames": len(frames), "rows": _json_rows(rows)}


def panoptic_frames(rig: str, seed: int, data: str | None = None) -> list[Frame]:
    """Frames of :data:`PANOPTIC_SEQUENCES` on ``rig`` (``HD31`` = every HD camera), simulated detections."""
    from dispose.data.panoptic import load_panoptic
    from dispose.data.paths import default_data_root
    from dispose.data.synthetic import simulate_detections
    root = Path(data) if data else default_data_root() / "panoptic"
    frames: list[Frame] = []
    for s in PANOPTIC_SEQUENCES:
        frames += load_panoptic(root / s, setup=None if rig == ALL_HD else rig)
    return simulate_detections(frames, seed=seed)


def exp_panoptic(args) -> dict:
    model = _load_model(args.checkpoint)
    out = {}
    for rig in args.rigs.split(","):
        frames = panoptic_frames(rig, args.seed, args.data)
        t0 = time.perf_counter()
        rows = _method_rows(frames, model, () if args.no_mvpose else ("mvpose",), None, "dispose-stage1")
        print(f"\n{rig}: {frames[0].cameras.num_views} cameras, {len(frames)} frames "
              f"({', '.join(PANOPTIC_SEQUENCES)}), simulated detections seed {args.seed}; "
              f"ids: {rows[0].scores.id_source}; {time.perf_counter() - t0:.0f} s")
        print(root_table(rows), flush=True)
        out[rig] = {"views": frames[0].cameras.num_views, "frames": len(frames), "rows": _json_rows(rows)}
    return out


def synthetic_prepared(seed: int, num_frames: int, model):
    from dispose.assignment.model import prepare_frame
    from dispose.data.synthetic import SceneConfig, generate_frames
    frames = generate_frames(SceneConfig(num_people=(1, 4), num_views=5, seed=seed), num_frames)
    return frames, [prepare_frame(f, model.cfg) for f in frames]


def exp_ablation(args) -> dict:
    model = _load_model(args.checkpoint)
    frames, prepared = synthetic_prepared(args.seed, args.num_frames, model)
    rows = []
    for v in ("direct", "direct-open-gate", "unconstrained", "projected"):
        outs, sec = associate_variant(model, prepared, v)
        res = score_roots_and_association(frames, [stage1_frame_result(o) for o in outs])
        rows.append(Row(v, res, ms=1000 * sec / len(frames)))
    print(f"synthetic 5-view ring/dome, 1-4 people, seed {args.seed}, {len(frames)} frames; shipped weights")
    print(root_table(rows))
    return {"rows": _json_rows(rows)}


def exp_grid(args) -> dict:
    model = _load_model(args.checkpoint)
    frames, prepared = synthetic_prepared(args.seed, args.num_frames, model)
    iters, steps = [int(x) for x in args.iters.split(",")], [int(x) for x in args.steps.split(",")]
    rate, ms = {}, {}
    for L in iters:
        for S in steps:
            outs, sec = associate_variant(with_sampling(model, S, L), prepared, "projected")
            r = score_roots_and_association(frames, [stage1_frame_result(o) for o in outs])
            rate[(L, S)], ms[(L, S)] = r.association.correct_edge_rate, 1000 * sec / len(frames)
            print(f"L={L} S={S}: {100 * rate[(L, S)]:.1f} % correct, {ms[(L, S)]:.1f} ms/frame", flush=True)
    header = ["Sinkhorn L \\ DDIM steps"] + [str(S) for S in steps]
    print(render_table(header, [[str(L)] + [f"{100 * rate[(L, S)]:.1f} / {ms[(L, S)]:.1f}" for S in steps]
                                for L in iters]))
    return {f"L{L}_S{S}": {"correct_edge_rate": rate[(L, S)], "ms_per_frame": ms[(L, S)]} for L in iters for S in steps}


EXPERIMENTS = {"shelf": exp_shelf, "panoptic": exp_panoptic, "ablation": exp_ablation, "grid": exp_grid}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dispose.experiments.stage1", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=tuple(EXPERIMENTS))
    p.add_argument("--checkpoint", default=None, help="Stage I checkpoint (default: the shipped one)")
    p.add_argument("--data", default=None, help="dataset folder (default: $DISPOSE_DATA/<dataset>)")
    p.add_argument("--rigs", default=",".join(GENERALIZATION_RIGS), help="panoptic: comma-separated setups")
    p.add_argument("--no-mvpose", action="store_true", help="panoptic: skip the mvpose reference")
    p.add_argument("--seed", type=int, default=None, help="detection / scene seed (panoptic 0, synthetic 2026)")
    p.add_argument("--num-frames", type=int, default=100, help="ablation / grid: synthetic frames")
    p.add_argument("--iters", default="1,2,4,8", help="grid: Sinkhorn iterations L")
    p.add_argument("--steps", default="1,5,10,20", help="grid: DDIM steps")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--json", default=None, help="write the numbers to this JSON file")
    args = p.parse_args(argv)
    if args.seed is None:
        args.seed = 0 if args.experiment == "panoptic" else 2026  # ours: held out (training uses seed 0 streams)
    torch.set_num_threads(args.threads)
    out = EXPERIMENTS[args.experiment](args)
    if args.json:
        Path(args.json).write_text(json.dumps({"experiment": args.experiment, "args": vars(args), **out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
