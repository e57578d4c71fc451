"""``dispose pseudo-label``: 2D pseudo-poses, correspondences and pseudo-3D with a training-free solver."""
from __future__ import annotations

from pathlib import Path

from dispose.cli.common import parse_range
from dispose.cli.datasets import load_dataset_frames
from dispose.pipeline.methods import PipelineConfig, make_solver
from dispose.solvers.pseudo_labels import PseudoLabelConfig, generate_pseudo_labels


def _guess_dataset(data: str) -> str:
    if data == "synthetic":
        return "synthetic"
    d = Path(data)
    if (d / "calibration_shelf.json").is_file():
        return "shelf"
    if (d / "calibration_campus.json").is_file():
        return "campus"
    return "panoptic"


def run(args) -> int:
    dataset = args.dataset or _guess_dataset(args.data)
    frames, info = load_dataset_frames(dataset, None if args.data == "synthetic" else args.data,
                                       parse_range(args.frames), args.simulate_detections, split="all"
                                       if dataset in ("shelf", "campus") and args.frames else "test")
    print(f"{dataset}: {len(frames)} frames; solver {args.solver}; writing {args.out}")
    solve = make_solver(args.solver, PipelineConfig())
    summary = generate_pseudo_labels(frames, solve, args.out, PseudoLabelConfig(), resume=not args.no_resume)
    print(f"labelled {summary.num_frames} frames ({summary.num_skipped} already done) in {summary.seconds:.1f} s")
    print(f"people: {summary.num_people} accepted, {summary.rejected_skeletons} skeletons rejected")
    print("people per frame:", dict(sorted(summary.people_per_frame.items())))
    print("views per person:", dict(sorted(summary.views_per_person.items())))
    return 0
