"""``dispose export PREDICTIONS --format csv|trc --out PATH``: a predictions file in another tool's format
(:mod:`dispose.pipeline.export`)."""
from __future__ import annotations

from pathlib import Path

from dispose.cli.common import check_output_dir, check_output_file
from dispose.errors import DisposeInputError
from dispose.pipeline.export import ExportOptions, write_csv, write_trc_files
from dispose.pipeline.output import read_predictions

DEFAULT_UP = {"csv": "z", "trc": "y"}  # as predicted; OpenSim's y up


def run(args) -> int:
    opts = ExportOptions(completed=args.completed, up=args.up or DEFAULT_UP[args.format])
    if args.format == "trc" and args.fps is None:
        raise DisposeInputError("a TRC file needs the frame rate", field="--fps",
                                fix="give the cameras' frame rate, e.g. --fps 30")
    if args.format == "csv":
        out = check_output_file(args.out, "--out", inputs=[args.predictions])
    else:
        out = check_output_dir(args.out, "--out", inputs=[args.predictions])
    preds = read_predictions(args.predictions)
    if args.format == "csv":
        write_csv(preds, out, opts)
        people = sum(p.poses.shape[0] for p in preds)
        print(f"wrote {out}: {len(preds)} frames, {people} people x 15 joints (mm, {opts.up} up)")
    else:
        written = write_trc_files(preds, out, args.fps, args.predictions, opts)
        print(f"wrote {len(written)} TRC file(s) to {Path(out)} (mm, {opts.up} up, {args.fps:g} frames/s): "
              + ", ".join(p.name for p in written[:10]) + (" ..." if len(written) > 10 else ""))
    return 0
