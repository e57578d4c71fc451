"""Small helpers shared by the command handlers: torch threads, frame ranges, JSON output, printing."""
from __future__ import annotations

import datetime
import functools
import json
import os
import platform
import shlex
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import torch

import dispose
from dispose import __version__
from dispose.data.frames import index_span
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_text, file_stats, files_below, tree_digest
from dispose.pipeline.methods import LEARNED, SHIPPED, STAGE2_ON

CODE_SUFFIXES = (".py", ".safetensors", ".yaml")  # what the package's code digest covers (code, shipped checkpoints)


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A digest of the installed package's code and shipped checkpoints (resumed runs compare it)."""
    return tree_digest(Path(dispose.__file__).parent, CODE_SUFFIXES)


def set_threads(n: int | None) -> None:
    if n:
        torch.set_num_threads(int(n))


def parse_range(text: str | None, flag: str = "--frames") -> range | None:
    """``"300:601"`` -> range(300, 601); None -> None. The range must be non-empty and start at >= 0."""
    if text is None:
        return None
    try:
        a, b = text.split(":")
        out = range(int(a), int(b))
    except ValueError:
        raise DisposeInputError(f"bad frame range '{text}'", field=flag, fix="write START:STOP, e.g. 300:601") from None
    if out.start < 0 or len(out) == 0:
        raise DisposeInputError(f"frame range '{text}' is empty or starts below 0", field=flag,
                                fix="write START:STOP with 0 <= START < STOP (STOP excluded), e.g. 300:601")
    return out


def check_positive(value: int, flag: str, what: str) -> int:
    """``value`` if >= 1, else an error naming ``flag``."""
    if value < 1:
        raise DisposeInputError(f"{what} must be >= 1, got {value}", field=flag, fix=f"pass {flag} 1 or more")
    return value


def check_output_file(path: str | Path, flag: str, inputs: Sequence[str | Path] = ()) -> Path:
    """An output file path that can be written and would not replace an input.

    ``inputs``: files or folders the command reads; the output may be none of them, nor inside one
    of the folders.
    """
    path = Path(path)
    if path.is_dir():
        raise DisposeInputError("is a folder", file=path, field=flag, fix="give a file name, e.g. out/poses.json")
    target = path.resolve()
    _check_outside_inputs(path, flag, inputs, "overwrite")
    if not _writable_parent(target):
        raise DisposeInputError("cannot be written here (no writable folder)", file=path, field=flag,
                                fix="choose a location you can write to")
    return path


def _check_outside_inputs(path: Path, flag: str, inputs: Sequence[str | Path], verb: str) -> None:
    """Refuse an output ``path`` that is one of the ``inputs`` or lies inside an input folder."""
    target = path.resolve()
    for given in inputs:
        src = Path(given).resolve()
        if target == src or (src.is_dir() and src in target.parents):
            raise DisposeInputError(f"would {verb} the input {given}", file=path, field=flag,
                                    fix="write the output somewhere else")


def _writable_parent(target: Path) -> bool:
    """Whether the nearest existing folder above the absolute ``target`` lets us create entries."""
    parent = next((p for p in target.parents if p.exists()), None)
    return parent is not None and parent.is_dir() and can_create_in(parent)


def can_create_in(folder: Path) -> bool:
    """Whether files can be created in the existing ``folder``: its permissions allow it and a probe file
    can be made there (and is removed); a read-only file system, or permissions that ``os.access`` does not
    see (ACLs, network file systems), fail the probe."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        fd, name = tempfile.mkstemp(prefix=".dispose-write-check-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    try:
        os.unlink(name)
    except OSError:
        pass
    return True


def check_recording_files(calibration: str | None, detections: str | None) -> None:
    """``--calibration FILE --detections DIR`` name a recording: both are given and both exist."""
    if not (calibration and detections):
        flag = "--detections" if calibration else "--calibration"
        raise DisposeInputError(f"a recording needs {flag} too", field=flag,
                                fix="give --calibration FILE and --detections DIR together")
    for flag, path in (("--calibration", calibration), ("--detections", detections)):
        if not Path(path).exists():
            raise DisposeInputError("not found", file=path, field=flag, fix="check the path")


def check_output_dir(path: str | Path, flag: str, inputs: Sequence[str | Path] = ()) -> Path:
    """An output folder path: an existing folder that can be written or a new one in a writable place,
    not one of the ``inputs`` (files or folders the command reads) and not inside an input folder."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DisposeInputError("exists and is not a folder", file=path, field=flag,
                                fix="give a folder name (it is created if missing)")
    _check_outside_inputs(path, flag, inputs, "write into")
    if not path.exists() and not _writable_parent(path.resolve()):
        raise DisposeInputError("cannot be created here (no writable folder)", file=path, field=flag,
                                fix="choose a location you can write to")
    if path.exists() and not can_create_in(path):
        raise DisposeInputError("the folder cannot be written (read-only, or no write permission)", file=path,
                                field=flag, fix="choose a folder you can write to, or make this one writable")
    return path


def cpu_name() -> str:
    """The CPU model (``/proc/cpuinfo``'s "model name" on Linux, else ``platform.processor()``; "" unknown)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def provenance(argv: Sequence[str] | None = None) -> dict:
    """What produced a result file: the dispose version, the command line (``dispose`` + ``argv``; default
    this process's arguments), the time (UTC), torch, Python, the CPU and torch's thread count."""
    return {"dispose": __version__, "command": shlex.join(["dispose", *(sys.argv[1:] if argv is None else argv)]),
            "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "torch": torch.__version__, "python": platform.python_version(), "cpu": cpu_name(),
            "torch_threads": torch.get_num_threads()}


def checkpoint_identity(checkpoint: str | None) -> object:
    """How a result names a checkpoint flag: ``"shipped"`` (None or "shipped") or its resolved path and its
    files' sizes and modification times."""
    if checkpoint is None or checkpoint == SHIPPED:
        return SHIPPED
    path = Path(checkpoint).resolve()
    if not path.exists():
        return str(path)  # the method's loader reports it
    files = files_below(path)
    return {"path": str(path), "files": file_stats(files, [str(f.relative_to(path)) if path.is_dir() else f.name
                                                           for f in files])}


def method_checkpoints(method: str, checkpoint: str | None, stage2_checkpoint: str | None) -> dict:
    """The checkpoints a method's result came from (:func:`checkpoint_identity` of each it uses; none for the
    training-free methods)."""
    if method == "dispose":
        return {"checkpoint": checkpoint_identity(checkpoint),
                "stage2_checkpoint": checkpoint_identity(stage2_checkpoint)}
    if method in LEARNED:
        return {"checkpoint": checkpoint_identity(checkpoint)}
    if method in STAGE2_ON:
        return {"stage2_checkpoint": checkpoint_identity(stage2_checkpoint or checkpoint)}
    return {}


def frame_span(frames) -> str | dict[str, str] | None:
    """The frame indices of ``frames`` as ``"FIRST..LAST"``, per sequence (``frame.meta["sequence"]``) when they
    come from several (their frame numbers may overlap); None without frames."""
    if not frames:
        return None
    sequences: dict[str, list] = {}
    for f in frames:
        sequences.setdefault(str(f.meta.get("sequence", "")), []).append(f)
    if len(sequences) == 1:
        return index_span(frames)
    return {name: index_span(members) for name, members in sequences.items()}


def write_json(path: str | Path | None, data: dict) -> None:
    if path:
        atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False, default=float))
        print(f"wrote {path}")


def print_panoptic15_scores(method: str, scores) -> None:
    """Print the pose, root and (when identities are known) association tables of
    :func:`dispose.pipeline.run.score_panoptic15` ``scores``, each under a caption."""
    from dispose.evaluation import format_association_table, format_pose_table, format_root_table
    print("3D poses (AP at 25..150 mm of the mean per-joint error, VoxelPose protocol):")
    print(format_pose_table({method: scores.pose}, include_map=True, style="text"))
    print("\nroots (mid-hip position; AP at 25..150 mm, MDE = mean distance error):")
    print(format_root_table({method: scores.root}, style="text"))
    if scores.association is not None:
        print("\ncross-view association (against the true identity of every detection):")
        print(format_association_table(scores.association, style="text"))


def camera_names(text: str | None) -> tuple[str, ...]:
    """``--cameras a,b,c`` as names (blank ones kept, for :func:`~dispose.data.calibration.select_cameras`
    to refuse); () when not given."""
    return tuple(text.split(",")) if text else ()


def reading_values(args) -> dict:
    """The recording-reading flags of a command (``--cameras``, ``--setup``, ``--min-score``,
    ``--first-frame``) as ``{RecordingConfig field: value}`` (camera names stripped; a flag the command
    lacks, or left out, at its default: (), "", 0.0, 0)."""
    return {"cameras": tuple(c.strip() for c in camera_names(getattr(args, "cameras", None))),
            "setup": getattr(args, "setup", None) or "", "min_score": float(getattr(args, "min_score", 0.0) or 0.0),
            "first_frame": int(getattr(args, "first_frame", 0) or 0)}


def parse_image_size(text: str | None) -> tuple[int, int] | None:
    """``--image-size WxH`` as ``(W, H)`` pixels (None when not given)."""
    if not text:
        return None
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise DisposeInputError(f"bad image size '{text}'", field="--image-size",
                                fix="write WIDTHxHEIGHT, e.g. 1920x1080") from None
    if w < 1 or h < 1:
        raise DisposeInputError(f"image size '{text}' is not positive", field="--image-size",
                                fix="write WIDTHxHEIGHT in pixels, e.g. 1920x1080")
    return w, h
