"""The ``dispose`` command line: ``dispose <command> --help`` documents each command.

Handlers live in one module per command and are imported lazily, so that
``dispose --help`` is instant and a broken optional dependency of one command
does not break the others.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
import time
import warnings
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from pathlib import Path

from dispose.errors import DisposeInputError

# "oracle" is an evaluation reference (ground-truth association + plain DLT), only for `dispose eval`
# "<solver>+stage2": the training-free association refined by Stage II (its Stage II checkpoint: either flag)
METHODS = ("triangulate", "compose", "mvpose", "dispose-stage1", "dispose", "compose+stage2", "mvpose+stage2",
           "oracle")
# = dispose.precision.PRECISIONS, literal so that `dispose --help` does not import torch (tested)
PRECISIONS = ("float32", "bfloat16")


EVAL_ONLY = ("oracle",)  # needs the dataset's ground truth
# the formats of dispose.data.calibration.load_calibration, literal for the same reason as PRECISIONS (tested)
CALIBRATION_KINDS = "native, VoxelPose, Panoptic, 4D Association, EasyMocap intri.yml/extri.yml or Anipose / Pose2Sim TOML"


def _add_method(p: argparse.ArgumentParser, default: str, with_ground_truth: bool = False) -> None:
    """``with_ground_truth``: the command has the dataset's ground truth (``eval``), so ``oracle`` is offered."""
    choices = METHODS if with_ground_truth else tuple(m for m in METHODS if m not in EVAL_ONLY)
    p.add_argument("--method", default=default, choices=choices,
                   help=f"association / estimation method (default: {default})")
    p.add_argument("--checkpoint", default=None,
                   help="Stage I checkpoint for dispose / dispose-stage1 (a `dispose train stage1` run folder "
                        "or its .safetensors), Stage II checkpoint for <solver>+stage2 (default: the shipped one; 'shipped' names it too)")
    p.add_argument("--stage2-checkpoint", default=None,
                   help="Stage II checkpoint for dispose / <solver>+stage2 (a `dispose train stage2` run folder "
                        "or its .safetensors; default: the shipped one). After `dispose train all --out RUN`: "
                        "--checkpoint RUN/stage1 --stage2-checkpoint RUN/stage2")
    p.add_argument("--precision", default="float32", choices=PRECISIONS,
                   help="dtype of the Stage I denoiser's sampling calls for dispose / dispose-stage1 (default "
                        "float32; bfloat16 is faster on CPUs with avx512_bf16, see docs/benchmarks.md)")


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes of one torch thread each, frames split between them (default 1; "
                        "2 uses both cores of a 2-core machine, see docs/benchmarks.md)")
    p.add_argument("--batch-frames", type=int, default=32,
                   help="frames per batched Stage I / Stage II call (default 32; 1 = frame by frame)")


def _add_reading_options(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """How the detections of a calibrated recording are read: the same flags for predict, pseudo-label and train."""
    p.add_argument("--cameras", default=None, help=f"{prefix}comma-separated camera names to use (default: all)")
    p.add_argument("--setup", default=None,
                   help=f"{prefix}Panoptic camera setup (CMU0, CMU0(3)..CMU0(7), CMU1..CMU4; default: every camera)")
    p.add_argument("--min-score", type=float, default=0.0,
                   help=f"{prefix}treat 2D keypoints scoring below this as missing (a detection left with none is "
                        "dropped; COCO files: also detections whose score is below it; default 0)")
    p.add_argument("--first-frame", type=int, default=0,
                   help=f"{prefix}BODY25 text files: the frame index of the file's first frame (default 0)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dispose", description="Multi-view multi-person 3D human pose estimation without 3D labels.",
        epilog="Run dispose COMMAND --help for the options of each command.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("demo", help="synthetic scene end to end: metrics table, predictions and a PNG")
    p.add_argument("--out", default="dispose_demo", help="output folder (default: ./dispose_demo)")
    p.add_argument("--seed", type=int, default=0, help="scene seed")
    p.add_argument("--frames", type=int, default=20, help="number of synthetic frames")
    p.add_argument("--views", type=int, default=5, help="number of cameras")
    p.add_argument("--people", type=int, default=4, help="maximum number of people")
    _add_method(p, "dispose", with_ground_truth=True)

    p = sub.add_parser("calibration", help="check a calibration: its cameras and rig; convert it to the native format",
                       description="Read a calibration in any format that predict reads, print each camera (image "
                                   "size, focal length, field of view, distortion, centre in mm) and the rig "
                                   "(its span, the point the cameras look at), and optionally write it in the "
                                   "native format (docs/formats.md), e.g. to fix the length unit of a TOML file.")
    p.add_argument("calibration", help=f"calibration file ({CALIBRATION_KINDS})")
    p.add_argument("--units", default=None, choices=("mm", "cm", "m"),
                   help="the file's length unit, for formats that do not fix one (Anipose / Pose2Sim TOML: "
                        "default guessed from the rig's size, with a warning; EasyMocap: default m)")
    p.add_argument("--image-size", default=None, metavar="WxH",
                   help="every camera's image size, when the calibration gives none (VoxelPose layout, EasyMocap)")
    p.add_argument("--setup", default=None,
                   help="Panoptic camera setup (CMU0, CMU0(3)..CMU0(7), CMU1..CMU4; default: every camera)")
    p.add_argument("--cameras", default=None, help="comma-separated camera names to keep (default: all)")
    p.add_argument("--level", action="store_true",
                   help="rotate the world so that z points up, from the cameras' orientations (for cameras mounted "
                        "upright, without roll: e.g. the first-camera worlds of Anipose, FreeMoCap, SLEAP)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="write the cameras read (in mm; levelled with --level) to this native-format JSON file")

    p = sub.add_parser("predict", help="3D poses for every frame of your own calibrated data")
    p.add_argument("--calibration", required=True, help=f"calibration file ({CALIBRATION_KINDS})")
    p.add_argument("--detections", required=True,
                   help="folder of 2D detections: COCO keypoint JSON per camera, BODY25 text per camera, "
                        "a folder of OpenPose --write_json files (or EasyMocap annots) per camera, or a "
                        "VoxelPose-layout pred_*.pkl")
    p.add_argument("--out", required=True, help="output JSON file (format in docs/formats.md)")
    p.add_argument("--image-size", default=None, help="WxH when the calibration does not give it")
    _add_reading_options(p)
    p.add_argument("--frames", default=None, metavar="START:STOP",
                   help="only these frames (the detection files' frame indices, STOP excluded; default: all)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="also write PNGs of some frames there: the 3D skeletons and their reprojection over "
                        "each camera's 2D detections")
    p.add_argument("--max-figures", type=int, default=None, metavar="N",
                   help="with --figures: at most N frames, evenly spaced (default 10)")
    p.add_argument("--no-resume", action="store_true",
                   help="predict every frame again instead of continuing an interrupted run (whose finished "
                        "frames are kept in OUT.partial/)")
    p.add_argument("--keep-implausible", action="store_true",
                   help="keep the people that the anatomy check would remove (fewer than --min-joints (default 4) "
                        "triangulated joints, or "
                        "3 implausible limbs; their implausible joints stay out): under heavy occlusion those can be "
                        "real people (docs/results.md, \"Occluded people and the anatomy filter\")")
    p.add_argument("--min-joints", type=int, default=None, metavar="N",
                   help="a person needs N triangulated joints of 15 (default 4): fewer keeps people seen only "
                        "in part (cut by the image edges, behind a bench or a table) while the limb check "
                        "stays on, which --keep-implausible turns off too")
    _add_method(p, "dispose")
    _add_run_options(p)

    p = sub.add_parser("export", help="write a predictions file as CSV or as TRC marker files (OpenSim, Pose2Sim)",
                       description="Convert the output of dispose predict: --format csv writes one row per frame, "
                                   "person and joint (mm); --format trc writes one TRC marker file per track "
                                   "(person across frames) into the folder --out. Joints that were not "
                                   "triangulated are left out (empty cells, NaN in TRC).")
    p.add_argument("predictions", help="a predictions file written by dispose predict")
    p.add_argument("--format", required=True, choices=("csv", "trc"), help="output format")
    p.add_argument("--out", required=True,
                   help="csv: the output file; trc: the output folder (track_<k>.trc for each track)")
    p.add_argument("--fps", type=float, default=None, help="trc: the frame rate of the frame numbers (required)")
    p.add_argument("--up", default=None, choices=("y", "z"),
                   help="the world's up axis in the output: z as predicted (csv default) or y as OpenSim "
                        "expects (trc default; (x, y, z) -> (y, z, x), as Pose2Sim)")
    p.add_argument("--completed", action="store_true",
                   help="also write the joints seen in one camera only, at their single-view completion")
    p.add_argument("--units", default=None, choices=("m", "mm"),
                   help="trc: the length unit (default m: Pose2Sim reads metres only; OpenSim reads either)")
    p.add_argument("--marker-names", default=None, choices=("dispose", "pose2sim"),
                   help="trc: the markers' names, dispose's (neck, l_shoulder, ...; default) or Pose2Sim's "
                        "(Neck, LShoulder, ...)")
    p.add_argument("--smooth", type=float, default=None, metavar="HZ",
                   help="trc: low-pass each track's joints at this cut-off frequency: a zero-phase Butterworth "
                        "filter of order 4, Pose2Sim's default (there 6 Hz); a missing joint stays missing and "
                        "no gap is bridged (default: as predicted)")

    p = sub.add_parser("eval", help="run a method on a dataset's test split and print the paper's table rows")
    p.add_argument("dataset", choices=("shelf", "campus", "panoptic", "synthetic"))
    p.add_argument("--data", default=None, help="dataset folder (default: $DISPOSE_DATA/<dataset>)")
    p.add_argument("--json", default=None, help="write the figures to this JSON file")
    p.add_argument("--simulate-detections", type=int, default=None, metavar="SEED",
                   help="Panoptic: draw 2D detections with the scene generator's noise model (seed)")
    p.add_argument("--setup", default=None, help="Panoptic camera setup (default CMU0)")
    p.add_argument("--frames", default=None, help="frame range START:STOP (default: the test split)")
    p.add_argument("--head", default=None, choices=("voxelpose", "dispose_release", "both"),
                   help="Shelf/Campus head-joint convention for PCP (default both)")
    _add_method(p, "dispose", with_ground_truth=True)
    _add_run_options(p)

    p = sub.add_parser("pseudo-label", help="make 2D/3D pseudo-labels with a training-free solver",
                       description="Associate each frame's 2D detections across views with a training-free solver, "
                                   "triangulate, filter and curate them, and store the result (resumable; "
                                   "docs/pseudo_labels.md). `dispose train --pseudo-labels` reads a recording's.")
    p.add_argument("--data", default=None, help="dataset folder (shelf, campus or a panoptic sequence) or 'synthetic'")
    p.add_argument("--calibration", default=None,
                   help="instead of --data, your own recording: its calibration (with image sizes)")
    p.add_argument("--detections", default=None, help="the recording's 2D detections folder (as for predict)")
    p.add_argument("--image-size", default=None, metavar="WxH",
                   help="a recording whose calibration gives no image sizes (VoxelPose layout): every camera's size")
    _add_reading_options(p, "a recording: ")
    p.add_argument("--dataset", default=None, choices=("shelf", "campus", "panoptic", "synthetic"),
                   help="dataset kind (default: guessed from the folder)")
    p.add_argument("--solver", default="compose", choices=("compose", "mvpose"),
                   help="association solver: compose (exact cover, default) or mvpose (low-rank matching)")
    p.add_argument("--out", required=True, help="output pseudo-label folder (resumable)")
    p.add_argument("--frames", default=None, metavar="START:STOP",
                   help="frame indices START <= i < STOP (a recording: the detection files' own indices; "
                        "default: a dataset's test split, every frame of a recording, synthetic 0:100)")
    p.add_argument("--simulate-detections", type=int, default=None, metavar="SEED",
                   help="Panoptic (required) / synthetic: draw 2D detections with the noise model and this seed")
    p.add_argument("--no-resume", action="store_true", help="start over instead of resuming")

    p = sub.add_parser("train", help="train Stage I, Stage II or both (self-supervised)")
    p.add_argument("stage", choices=("stage1", "stage2", "all"))
    p.add_argument("--out", required=True, help="run folder: checkpoints, config, loss curves")
    p.add_argument("--config", default=None, help="YAML training config (default: built-in defaults)")
    p.add_argument("--steps", type=int, default=None, help="override the number of steps")
    p.add_argument("--seed", type=int, default=None, help="override the seed")
    p.add_argument("--rig", default=None, help="camera rigs: random, or (Stage I) a Panoptic setup like CMU0 "
                   "(default: the config's data.rig, else random)")
    p.add_argument("--calibration", default=None,
                   help="train on your own recording: its calibration (any format predict reads, with image sizes)")
    p.add_argument("--detections", default=None,
                   help="the recording's 2D detections folder (as for predict; no ground truth needed)")
    p.add_argument("--image-size", default=None, metavar="WxH",
                   help="with a recording whose calibration gives no image sizes (VoxelPose layout): every camera's size")
    _add_reading_options(p, "with a recording: ")
    p.add_argument("--frames", default=None,
                   help="the recording's frames START:STOP to train on (the detection files' own frame "
                        "indices; BODY25 text: 0 = the files' first frame, or the number given by --first-frame; "
                        "default: all)")
    p.add_argument("--synthetic-share", type=float, default=None, metavar="S",
                   help="with a recording: share S in [0, 1) of training frames from synthetic scenes (default 0)")
    p.add_argument("--pseudo-labels", default=None, metavar="LABELS",
                   help="with a recording: use the stored labels of `dispose pseudo-label --calibration FILE "
                        "--detections DIR --out LABELS` instead of labelling the frames again (its frames only)")
    p.add_argument("--roots", default=None, choices=("pseudo", "stage1"),
                   help="Stage II training roots: pseudo (release: pseudo-3D roots + jitter, the default) or "
                        "stage1 (paper: Stage I's roots; `all`: the Stage I it just trained)")
    p.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="fine-tune from a checkpoint ('shipped', a run folder or its .safetensors; `all`: a "
                        "`train all` folder); its model config replaces the run's")
    p.add_argument("--resume", action="store_true", help="resume from the run folder's last checkpoint")
    p.add_argument("--oracle-labels", action="store_true",
                   help="ABLATION: train on the simulator's true correspondences instead of pseudo-labels")

    p = sub.add_parser("bench", help="speed and memory benchmarks (prints and writes JSON)")
    p.add_argument("what", choices=("stage1", "solvers", "pipeline", "sinkhorn", "all"))
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.add_argument("--quick", action="store_true", help="fewer repeats and sizes (for smoke tests)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    parser.set_defaults(command_parsers=sub.choices)  # _parse names the command in its usage errors
    return parser


_HANDLERS = {
    "demo": "dispose.cli.demo",
    "calibration": "dispose.cli.calibration",
    "predict": "dispose.cli.predict",
    "export": "dispose.cli.export",
    "eval": "dispose.cli.evaluate",
    "pseudo-label": "dispose.cli.pseudo_label",
    "train": "dispose.cli.train",
    "bench": "dispose.cli.bench",
}


_PACKAGE_DIR = str(Path(__file__).resolve().parent.parent)


@contextmanager
def _plain_warnings(command: str):
    """Show dispose's own warnings as ``dispose COMMAND: warning: ...`` lines (no source line), each
    text once per command (e.g. a file check repeated when training reads a recording twice);
    warnings of other packages keep Python's format."""
    default = warnings.showwarning
    shown: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, UserWarning) and str(Path(filename).resolve()).startswith(_PACKAGE_DIR):
            if str(message) not in shown:
                shown.add(str(message))
                from tqdm import tqdm
                tqdm.write(f"dispose {command}: warning: {message}", file=sys.stderr)  # not glued to a running bar
        else:
            default(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = default


@contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (``kill``, a job scheduler) stops a command as Ctrl-C does, so that what is done is
    saved (pseudo-labels flush their buffer; training saves a checkpoint)."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


# ours: a rank > 0 that fails quietly (a usage or input error, which rank 0 reports) waits this long before it
# exits: torchrun stops the other ranks when one fails, and could otherwise stop rank 0 before it has printed
QUIET_RANK_ERROR_DELAY_S = 3.0


def main(argv: list[str] | None = None) -> int:
    if os.environ.get("RANK", "0") != "0":  # under torchrun rank 0 speaks for the job
        code: int | str | None = 1
        try:
            with open(os.devnull, "w") as quiet, redirect_stdout(quiet):
                code = _main(argv, quiet_errors=True)
        except SystemExit as e:  # argparse's usage errors
            code = e.code
            raise
        finally:
            if code not in (0, None, 130):  # not after Ctrl-C
                time.sleep(QUIET_RANK_ERROR_DELAY_S)
        return code
    return _main(argv)


def _main(argv: list[str] | None, quiet_errors: bool = False) -> int:
    """The command; ``quiet_errors`` (ranks > 0 of torchrun): usage and input errors are left to
    rank 0, which reports the same ones (unexpected exceptions still print their traceback)."""
    parser = build_parser()
    if quiet_errors:
        with open(os.devnull, "w") as quiet, redirect_stderr(quiet):
            args = _parse(parser, argv)
    else:
        args = _parse(parser, argv)
    if args.version:
        from dispose import __version__
        print(__version__)
        return 0
    if not args.command:
        parser.print_help()
        return 0
    try:
        with _plain_warnings(args.command), _sigterm_as_interrupt():
            module = importlib.import_module(_HANDLERS[args.command])  # Ctrl-C during imports: a plain message
            return int(module.run(args) or 0)
    except DisposeInputError as e:
        if not quiet_errors:
            print(f"dispose {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file the command reads or writes: name it instead of a traceback
        where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f)
        print(f"dispose {args.command}: error: {where + ': ' if where else ''}{e.strerror or e} "
              "(fix: check the path, its permissions and the free disk space)", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # training and labelling say what they saved and how to resume
        if not quiet_errors:
            # on a line of its own: a progress bar may hold the cursor
            print(f"\ndispose {args.command}: interrupted{': ' + str(e) if str(e) else ''}", file=sys.stderr)
        return 130
    except RuntimeError as e:  # Ctrl-C inside an import may surface wrapped (e.g. "Error calling __set_name__")
        if not _caused_by_interrupt(e):
            raise
        if not quiet_errors:
            print(f"dispose {args.command}: interrupted", file=sys.stderr)
        return 130


def _parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``parser.parse_args``, but an unknown flag is reported with the usage of its command
    (``usage: dispose predict ...``), not the top-level one."""
    args, extra = parser.parse_known_args(argv)
    parsers = vars(args).pop("command_parsers")  # not a setting: commands see only their flags
    if extra:
        (parsers.get(args.command, parser) if args.command else parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command line, for the results' provenance
    return args


def _caused_by_interrupt(e: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in the exception's cause / context chain."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


if __name__ == "__main__":
    sys.exit(main())
