"""``dispose demo``: a synthetic scene end to end, in well under two minutes on a laptop CPU."""
from __future__ import annotations

from dispose.configio import config_to_dict
from dispose.errors import DisposeInputError
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.output import write_predictions
from dispose.pipeline.run import run_method, score_panoptic15
from dispose.pipeline.visualize import plot_frame
from dispose.cli.common import (check_output_dir, check_positive, method_checkpoints, print_panoptic15_scores,
                                provenance, write_json)


def run(args) -> int:
    for flag, value, what in (("--frames", args.frames, "the number of frames"),
                              ("--views", args.views, "the number of cameras"),
                              ("--people", args.people, "the number of people")):
        check_positive(value, flag, what)
    if args.views < 2:
        raise DisposeInputError(f"a multi-view scene needs at least 2 cameras, got {args.views}", field="--views",
                                fix="pass --views 2 or more")
    out = check_output_dir(args.out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    scene = SceneConfig(num_people=(1, args.people), num_views=args.views, seed=args.seed)
    frames = generate_frames(scene, args.frames)
    print(f"synthetic scene: {len(frames)} frames, {args.views} cameras, up to {args.people} people (seed {args.seed})")
    cfg = PipelineConfig(stage1_precision=args.precision)
    method = make_method(args.method, cfg, args.checkpoint, args.stage2_checkpoint)
    preds, timing = run_method(method, frames, desc=args.method)
    scores = score_panoptic15(frames, preds)
    print(f"\nmethod {args.method}: {timing.ms_per_frame:.1f} ms per frame\n")
    print_panoptic15_scores(args.method, scores)
    settings = {**method_checkpoints(args.method, args.checkpoint, args.stage2_checkpoint), "precision": args.precision,
                "scene_config": config_to_dict(scene), "pipeline_config": config_to_dict(cfg)}
    write_predictions(out / "predictions.json", preds, args.method, frames[0].cameras.names if frames else None,
                      settings=settings)
    busiest = max(range(len(frames)), key=lambda i: frames[i].gt.num_people if frames[i].gt is not None else 0)
    plot_frame(frames[busiest], preds[busiest], out / "scene.png",
               title=f"{args.method}: frame {busiest} (dashed: ground truth)")
    write_json(out / "metrics.json", {
        "method": args.method, "ms_per_frame": timing.ms_per_frame,
        "pose": scores.pose.to_json_dict(), "root": scores.root.to_json_dict(),
        "association": None if scores.association is None else scores.association.to_json_dict(),
        **settings,
        "provenance": provenance(getattr(args, "argv", None))})
    print(f"wrote {out / 'predictions.json'} and {out / 'scene.png'}")
    return 0
