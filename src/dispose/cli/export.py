"""``dispose export PREDICTIONS --format csv|trc --out PATH``: a predictions file in another tool's format
(:mod:`dispose.pipeline.export`)."""
from __future__ import annotations

import math
from pathlib import Path

from dispose.cli.common import check_output_dir, check_output_file
from dispose.errors import DisposeInputError
from dispose.pipeline.export import ExportOptions, write_csv, write_trc_files
from dispose.pipeline.output import read_predictions
from dispose.pipeline.smoothing import check_cutoff

DEFAULT_UP = {"csv": "z", "trc": "y"}  # as predicted; OpenSim's y up
TRC_ONLY = {"fps": "--fps", "units": "--units", "marker_names": "--marker-names", "smooth": "--smooth"}


def run(args) -> int:
    if args.format == "csv":
        given = [flag for key, flag in TRC_ONLY.items() if getattr(args, key) is not None]
        if given:
            raise DisposeInputError(f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to TRC files only "
                                    "(the CSV has no time column, its "
                                    "coordinates are in mm and its joints named as dispose names them)",
                                    field=given[0], fix=f"drop {' '.join(given)}, or use --format trc")
    elif args.fps is None:
        raise DisposeInputError("a TRC file needs the frame rate", field="--fps",
                                fix="give the cameras' frame rate, e.g. --fps 30")
    if args.smooth is not None:
        check_cutoff(args.smooth, math.inf)  # --smooth 0 is no request to leave the joints as they are
    opts = ExportOptions(completed=args.completed, up=args.up or DEFAULT_UP[args.format], units=args.units or "m",
                         marker_names=args.marker_names or "dispose", smooth_hz=args.smooth or 0.0)
    if args.format == "csv":
        out = check_output_file(args.out, "--out", inputs=[args.predictions])
    else:
        out = check_output_dir(args.out, "--out", inputs=[args.predictions])
    preds = read_predictions(args.predictions)
    people = sum(p.poses.shape[0] for p in preds)
    if args.format == "csv":
        write_csv(preds, out, opts)
        print(f"wrote {out}: {len(preds)} frames, {people} people x 15 joints (mm, {opts.up} up)")
        return 0
    written = write_trc_files(preds, out, args.fps, args.predictions, opts)
    if not written:
        print(f"{args.predictions} holds no people: no TRC file written")
        return 0
    smoothed = f", low-passed at {opts.smooth_hz:g} Hz" if opts.smooth_hz else ""
    print(f"wrote {len(written)} TRC file(s) to {Path(out)} ({opts.units}, {opts.up} up, {args.fps:g} frames/s"
          f"{smoothed}): "
          + ", ".join(p.name for p in written[:10]) + (" ..." if len(written) > 10 else ""))
    return 0
