"""``dispose eval``: a method on a dataset's test split, printed as the paper's table rows."""
from __future__ import annotations

from pathlib import Path

from dispose.cli.common import parse_range, write_json
from dispose.configio import config_to_dict
from dispose.data.paths import default_data_root
from dispose.errors import DisposeInputError
from dispose.evaluation import (format_association_table, format_bone_group_table, format_pcp_table,
                                format_pose_table, format_root_table)
from dispose.pipeline.methods import PipelineConfig, make_method
from dispose.pipeline.run import run_method, score_panoptic15, score_pcp


def _data_dir(args) -> Path:
    d = Path(args.data) if args.data else default_data_root() / args.dataset
    if not d.is_dir():
        raise DisposeInputError("dataset folder not found", file=d, field="--data",
                                fix=f"pass --data pointing at the {args.dataset} folder")
    return d


def _load_frames(args) -> tuple[list, dict]:
    frames_range = parse_range(args.frames)
    info: dict = {"dataset": args.dataset}
    if args.dataset in ("shelf", "campus"):
        from dispose.data.shelf import load_shelf_campus
        frames = load_shelf_campus(_data_dir(args), args.dataset, split="test", frames=frames_range)
        info["detections"] = frames[0].meta.get("detections") if frames else None
        if info["detections"] == "none":
            raise DisposeInputError("no 2D detections found", file=_data_dir(args), field="--data",
                                    fix="put the BODY25 files in DIR/openpose_body25 or a pred_*.pkl in DIR")
        return frames, info
    if args.dataset == "panoptic":
        from dispose.data.panoptic import load_panoptic
        from dispose.data.synthetic import simulate_detections
        if args.simulate_detections is None:
            raise DisposeInputError("Panoptic has no real 2D detections here", field="--simulate-detections",
                                    fix="pass --simulate-detections SEED to draw them with the noise model")
        root = _data_dir(args)
        seqs = [root] if (root / "hdPose3d_stage1_coco19").is_dir() else sorted(
            p for p in root.iterdir() if (p / "hdPose3d_stage1_coco19").is_dir())
        frames = []
        for s in seqs:
            frames += load_panoptic(s, setup=args.setup, frames=frames_range)
        frames = simulate_detections(frames, seed=args.simulate_detections)
        info.update(sequences=[s.name for s in seqs], setup=args.setup,
                    detections=f"SIMULATED with the scene generator's noise model, seed {args.simulate_detections}")
        print(f"NOTE: 2D detections are simulated (seed {args.simulate_detections}) on the real calibration "
              f"and ground truth of {', '.join(info['sequences'])}, setup {args.setup}")
        return frames, info
    from dispose.data.synthetic import SceneConfig, generate_frames
    seed = args.simulate_detections or 0
    scene = SceneConfig(num_people=(1, 4), num_views=5, seed=seed)
    frames = generate_frames(scene, len(frames_range) if frames_range else 100)
    info.update(scene=config_to_dict(scene))
    return frames, info


def run(args) -> int:
    frames, info = _load_frames(args)
    cfg = PipelineConfig()
    method = make_method(args.method, cfg, args.checkpoint)
    preds, timing = run_method(method, frames, desc=f"{args.dataset} / {args.method}")
    out = {"method": args.method, **info, "frames": len(frames), "ms_per_frame": timing.ms_per_frame,
           "pipeline_config": config_to_dict(cfg)}
    print(f"\n{args.dataset}, {len(frames)} frames, method {args.method} ({timing.ms_per_frame:.1f} ms per frame)")
    if args.dataset in ("shelf", "campus"):
        both = score_pcp(frames, preds, args.dataset)
        conventions = ("voxelpose", "dispose_release") if args.head == "both" else (args.head,)
        for conv in conventions:
            res = getattr(both, conv)
            print(f"\nPCP, head convention '{conv}':")
            print(format_pcp_table({args.method: res}, style="text"))
            print(format_bone_group_table({args.method: res}, style="text"))
            out[f"pcp_{conv}"] = res.to_json_dict()
    else:
        scores = score_panoptic15(frames, preds)
        print(format_pose_table({args.method: scores.pose}, include_map=True, style="text"))
        print(format_root_table({args.method: scores.root}, style="text"))
        out.update(pose=scores.pose.to_json_dict(), root=scores.root.to_json_dict())
        if scores.association is not None:
            print(format_association_table(scores.association, style="text"))
            out["association"] = scores.association.to_json_dict()
    write_json(args.json, out)
    return 0
