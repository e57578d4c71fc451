"""``dispose predict``: 3D poses for every frame of a user's calibrated data."""
from __future__ import annotations

import sys

from dispose.data.calibration import load_calibration
from dispose.data.user_detections import load_user_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.methods import PipelineConfig
from dispose.pipeline.output import write_predictions
from dispose.pipeline.parallel import MethodSpec
from dispose.pipeline.run import run_spec


def _calibration_options(args) -> dict:
    kw = {}
    if args.setup:
        kw["setup"] = args.setup
    if args.image_size:
        try:
            w, h = (int(x) for x in args.image_size.lower().split("x"))
        except ValueError:
            raise DisposeInputError(f"bad image size '{args.image_size}'", field="--image-size",
                                    fix="write WIDTHxHEIGHT, e.g. 1920x1080") from None
        kw["image_size"] = (w, h)
    return kw


def run(args) -> int:
    cams = load_calibration(args.calibration, **_calibration_options(args))
    if args.cameras:
        wanted = [c.strip() for c in args.cameras.split(",") if c.strip()]
        unknown = [c for c in wanted if c not in cams.names]
        if unknown:
            raise DisposeInputError(f"cameras {unknown} are not in the calibration", file=args.calibration,
                                    field="--cameras", fix=f"choose among {list(cams.names)}")
        cams = cams.subset([cams.names.index(c) for c in wanted])
    frames = load_user_frames(args.detections, cams, min_score=args.min_score, first_frame=args.first_frame)
    if not frames:
        print(f"dispose predict: warning: {args.detections} holds no detections (above --min-score) for any "
              "frame; the output will be empty", file=sys.stderr)
    print(f"{len(frames)} frames, {cams.num_views} cameras ({', '.join(cams.names)}), method {args.method}")
    spec = MethodSpec(args.method, PipelineConfig(stage1_precision=args.precision), args.checkpoint,
                      args.stage2_checkpoint)
    preds, timing = run_spec(spec, frames, args.workers, desc=args.method, batch_frames=args.batch_frames)
    write_predictions(args.out, preds, args.method)
    people = sum(p.poses.shape[0] for p in preds)
    print(f"wrote {args.out}: {people} people in {len(preds)} frames ({timing.ms_per_frame:.1f} ms per frame)")
    seen = sum(sum(len(v.poses) > 0 for v in f.views) >= 2 for f in frames)
    if people == 0 and seen:
        print(f"dispose predict: warning: no person found, although {seen} frames have detections in two or more "
              "cameras: check that the calibration fits the detections (camera names, world-to-camera R and t, "
              "t in millimetres, image size) and --min-score", file=sys.stderr)
    return 0
