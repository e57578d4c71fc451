"""``dispose eval``: a method on a dataset's test split, printed as the paper's table rows."""
from __future__ import annotations

import warnings

from dispose.cli.common import (check_output_file, check_positive, frame_span, method_checkpoints, parse_range,
                                print_panoptic15_scores, provenance, write_json)
from dispose.cli.datasets import load_dataset_frames
from dispose.configio import config_to_dict
from dispose.errors import DisposeInputError
from dispose.evaluation import format_bone_group_table, format_pcp_table
from dispose.evaluation.identity_metrics import MATCH_THRESHOLD_MM
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import run_spec, score_identities, score_panoptic15, score_pcp

# the datasets whose test frames are consecutive frames of recordings (synthetic frames are independent scenes)
TRACKED_DATASETS = ("shelf", "campus", "panoptic")

ORACLE_NOTE = ("ORACLE reference: detections are associated with the ground truth, then plain weighted DLT; "
               "a ceiling for these detections, not a method")


def run(args) -> int:
    check_positive(args.workers, "--workers", "the number of workers")
    check_positive(args.batch_frames, "--batch-frames", "the batch size")
    if args.json:
        check_output_file(args.json, "--json")  # before the evaluation, not after it
    if args.head is not None and args.dataset not in ("shelf", "campus"):
        raise DisposeInputError(f"--head chooses the head convention of Shelf/Campus PCP; {args.dataset} is scored "
                                "by AP, recall and MPJPE", field="--head", fix="drop --head")
    cfg = PipelineConfig(stage1_precision=args.precision)
    spec = MethodSpec(args.method, cfg, args.checkpoint, args.stage2_checkpoint).check()  # before the data
    frames, info = load_dataset_frames(args.dataset, args.data, parse_range(args.frames), args.simulate_detections,
                                       args.setup, split="test")
    if frames and all(f.gt is None for f in frames):  # e.g. Shelf / Campus without actorsGT.mat: nothing to score
        raise DisposeInputError(f"{args.dataset} here has no ground truth, so eval has nothing to score against",
                                file=info.get("data"), field="--data",
                                fix="put the dataset's ground truth there (Shelf/Campus: actorsGT.mat), or run "
                                    "dispose predict for poses without scores")
    preds, timing = run_spec(spec, frames, args.workers, desc=f"{args.dataset} / {args.method}",
                             batch_frames=args.batch_frames)
    out = {"method": args.method, **info, "frames": len(frames), "frame_indices": frame_span(frames),
           **method_checkpoints(args.method, args.checkpoint, args.stage2_checkpoint), "precision": args.precision,
           "ms_per_frame": timing.ms_per_frame, "pipeline_config": config_to_dict(cfg),
           "provenance": provenance(getattr(args, "argv", None))}
    if args.method == "oracle":
        out["note"] = ORACLE_NOTE
        print(f"NOTE: {ORACLE_NOTE}")
    where = f" from {info['data']}" if info.get("data") else ""
    print(f"\n{args.dataset}{where}, {len(frames)} frames, method {args.method} "
          f"({timing.ms_per_frame:.1f} ms per frame)")
    found = sum(p.poses.shape[0] for p in preds)
    nothing_right = False  # people were found, but none fits the ground truth
    if args.dataset in ("shelf", "campus"):
        both = score_pcp(frames, preds, args.dataset)
        nothing_right = found > 0 and sum(both.voxelpose.num_instances.values()) > 0 and both.voxelpose.average == 0
        conventions = ("voxelpose", "dispose_release") if args.head in (None, "both") else (args.head,)
        for conv in conventions:
            res = getattr(both, conv)
            print(f"\nPCP, head convention '{conv}':")
            print(format_pcp_table({args.method: res}, style="text"))
            print(format_bone_group_table({args.method: res}, style="text"))
            out[f"pcp_{conv}"] = res.to_json_dict()
    else:
        scores = score_panoptic15(frames, preds)
        print_panoptic15_scores(args.method, scores)
        out.update(pose=scores.pose.to_json_dict(), root=scores.root.to_json_dict())
        if scores.association is not None:
            out["association"] = scores.association.to_json_dict()
    if not any(len(v.poses) for f in frames for v in f.views):
        warnings.warn(f"no frame of {info.get('data', args.dataset)} has any 2D detection: every score above is 0 "
                      "for that reason (check the detection files)", stacklevel=2)
    if args.dataset in TRACKED_DATASETS:
        ids = score_identities(frames, preds)
        nothing_right = nothing_right or bool(found and ids.person_frames and not ids.matched)
        print(f"\nIdentities across frames (the tracks of dispose predict): {ids.id_switches} identity switches, "
              f"{ids.tracks_per_person:.2f} tracks per person ({ids.people} {'person' if ids.people == 1 else 'people'}; "
              f"{ids.matched} of "
              f"{ids.person_frames} person-frames matched within {MATCH_THRESHOLD_MM:g} mm)")
        out["identities"] = ids.to_json_dict()
    if nothing_right:
        warnings.warn(f"{found} people were found, but none fits the ground truth (no correct limb, or none within "
                      f"{MATCH_THRESHOLD_MM:g} mm of a ground-truth person): do the detections, the calibration and "
                      "the ground truth belong to the same frames and cameras?", stacklevel=2)
    write_json(args.json, out)
    return 0
