"""Training checkpoints: one directory per checkpoint, written atomically.

Layout of a run's checkpoint folder (see docs/training.md)::

    checkpoints/
      latest                   # text: name of the newest complete checkpoint, e.g. "step_00001000"
      step_00001000/
        model.safetensors      # unwrapped model.state_dict() (no "module." prefix)
        state.safetensors      # every tensor of the optimiser / scheduler / RNG / extra states
        state.json             # the rest of those states; tensors appear as {"__tensor__": key}
        config.yaml            # the run's typed config (dispose.configio.save_config)

No pickle is used: non-tensor state is JSON with a small lossless encoding for
tuples, non-string dict keys and numpy arrays, so a checkpoint can be read
without executing code. A checkpoint is first written into a hidden temporary
directory beside its final name, files fsynced, then renamed into place, and only
then is ``latest`` replaced (atomically); an interrupted save leaves the
previous checkpoints untouched. Only the newest ``keep_last`` are kept.

``load_model_weights`` accepts a key-migration hook (``renames``: old prefix ->
new prefix, ``drop``: prefixes to strip, e.g. a frozen backbone) so old
checkpoints are migrated in the loader, never by keeping dead parameters.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import safetensors.torch
import torch

from dispose.configio import config_to_dict, read_yaml, save_config
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write, atomic_write_text, fsync_path, plain_permissions
from dispose.training.distributed import unwrap_model
from dispose.training.seeding import capture_rng_state
from dispose.weights import apply_weights as load_into
from dispose.weights import read_safetensors

FORMAT_VERSION = 1
LATEST_FILE = "latest"
MODEL_FILE = "model.safetensors"
STATE_TENSORS_FILE = "state.safetensors"
STATE_JSON_FILE = "state.json"
CONFIG_FILE = "config.yaml"
STEP_DIGITS = 8


@dataclass
class CheckpointState:
    """Everything read back from one checkpoint directory (tensors on the CPU).

    Attributes:
        path: the checkpoint directory.
        step: optimiser steps completed when it was written.
        model_state: the model's state dict.
        optimizer_state / scheduler_state: their ``state_dict()``s (empty dict if none were saved).
        rng_state: python / numpy / torch (/ CUDA) generator states, see :func:`capture_rng_state`.
        extra: the caller's extra state (counters, best metric, ...).
        config: the saved run config as a plain dict (``load_config(cls, path / "config.yaml")`` types it).
    """

    path: Path
    step: int
    model_state: dict[str, torch.Tensor]
    optimizer_state: dict = field(default_factory=dict)
    scheduler_state: dict = field(default_factory=dict)
    rng_state: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- state <-> JSON + tensors

def encode_state(obj: Any, key: str, tensors: dict[str, torch.Tensor]) -> Any:
    """A JSON-able copy of ``obj``; every tensor / array is moved into ``tensors`` under a path key."""
    if isinstance(obj, torch.Tensor):
        tensors[key] = obj.detach().cpu().contiguous().clone()
        return {"__tensor__": key}
    if isinstance(obj, np.ndarray):
        tensors[key] = torch.from_numpy(np.ascontiguousarray(obj).reshape(-1).view(np.uint8).copy())
        return {"__ndarray__": key, "dtype": obj.dtype.str, "shape": list(obj.shape)}
    if isinstance(obj, tuple):
        return {"__tuple__": [encode_state(v, f"{key}.{i}", tensors) for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [encode_state(v, f"{key}.{i}", tensors) for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        if all(isinstance(k, str) and not k.startswith("__") for k in obj):
            return {k: encode_state(v, f"{key}.{k}", tensors) for k, v in obj.items()}
        return {"__dict__": [[encode_state(k, f"{key}.k{i}", tensors), encode_state(v, f"{key}.{i}", tensors)]
                             for i, (k, v) in enumerate(obj.items())]}
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store {type(obj).__name__} at '{key}' in a checkpoint "
                    f"(use tensors, arrays, numbers, strings, lists, tuples and dicts)")


def decode_state(obj: Any, tensors: Mapping[str, torch.Tensor]) -> Any:
    """Inverse of :func:`encode_state`."""
    if isinstance(obj, list):
        return [decode_state(v, tensors) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if "__tensor__" in obj:
        return tensors[obj["__tensor__"]]
    if "__ndarray__" in obj:
        raw = tensors[obj["__ndarray__"]].numpy()
        return raw.view(np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
    if "__tuple__" in obj:
        return tuple(decode_state(v, tensors) for v in obj["__tuple__"])
    if "__dict__" in obj:
        return {decode_state(k, tensors): decode_state(v, tensors) for k, v in obj["__dict__"]}
    return {k: decode_state(v, tensors) for k, v in obj.items()}


# ----------------------------------------------------------------------------- writing

def checkpoint_name(step: int) -> str:
    """Directory name of the checkpoint after ``step`` optimiser steps, e.g. ``step_00001000``."""
    return f"step_{step:0{STEP_DIGITS}d}"


def model_state_dict(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict of ``model`` with DDP / compile wrappers removed, as contiguous CPU copies."""
    return {k: v.detach().cpu().contiguous().clone() for k, v in unwrap_model(model).state_dict().items()}


def save_checkpoint(directory: str | Path, step: int, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None = None, scheduler: Any = None,
                    config: Any = None, extra: Mapping | None = None, *, keep_last: int = 0,
                    rng_state: Mapping | None = None) -> Path:
    """Write checkpoint ``step`` into ``directory`` atomically, update ``latest``, prune old ones.

    Args:
        directory: the run's checkpoint folder (created if needed).
        step: optimiser steps completed.
        model: the model (DDP-wrapped or not); its weights go to ``model.safetensors``.
        optimizer / scheduler: objects with ``state_dict()`` (or None).
        config: the run's typed config dataclass, saved as ``config.yaml`` (or None).
        extra: further JSON-/tensor-able state (counters, best metric ...).
        keep_last: keep only the newest this many checkpoints (0 keeps all).
        rng_state: generator states to store (default: :func:`capture_rng_state` now).

    Returns:
        The checkpoint directory.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / checkpoint_name(step)
    tmp = Path(tempfile.mkdtemp(dir=directory, prefix=f".tmp-{final.name}-"))
    plain_permissions(tmp)  # the checkpoint folder, once renamed, is readable like the rest of the run
    try:
        weights = model_state_dict(model)
        safetensors.torch.save_file(weights, str(tmp / MODEL_FILE), metadata={"step": str(step)})
        tensors: dict[str, torch.Tensor] = {}
        state = {
            "format_version": FORMAT_VERSION,
            "step": int(step),
            "optimizer": encode_state(optimizer.state_dict() if optimizer is not None else {}, "optimizer", tensors),
            "scheduler": encode_state(scheduler.state_dict() if scheduler is not None else {}, "scheduler", tensors),
            "rng": encode_state(dict(rng_state) if rng_state is not None else capture_rng_state(), "rng", tensors),
            "extra": encode_state(dict(extra or {}), "extra", tensors),
        }
        safetensors.torch.save_file(tensors, str(tmp / STATE_TENSORS_FILE))
        (tmp / STATE_JSON_FILE).write_text(json.dumps(state))
        if config is not None:
            save_config(config, tmp / CONFIG_FILE)
        for f in tmp.iterdir():
            plain_permissions(f)  # safetensors writes owner-only files
            fsync_path(f)
        if final.exists():  # re-saving the same step: move the old one aside first
            old = Path(tempfile.mkdtemp(dir=directory, prefix=f".old-{final.name}-"))
            os.replace(final, old / final.name)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        fsync_path(directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(directory / LATEST_FILE, final.name + "\n")
    if keep_last > 0:
        for old_dir in list_checkpoints(directory)[:-keep_last]:
            shutil.rmtree(old_dir, ignore_errors=True)
    return final


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Complete checkpoint directories in ``directory``, oldest first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [p for p in directory.glob("step_*") if p.is_dir() and (p / STATE_JSON_FILE).is_file()
             and p.name[5:].isdigit()]
    return sorted(found, key=lambda p: int(p.name[5:]))


# ----------------------------------------------------------------------------- reading

def load_checkpoint(path: str | Path) -> CheckpointState:
    """Read one checkpoint directory written by :func:`save_checkpoint`."""
    path = Path(path)
    if not (path / STATE_JSON_FILE).is_file():
        raise DisposeInputError("not a checkpoint directory (no state.json)", file=path,
                                fix="pass a step_XXXXXXXX folder written by dispose training")
    try:
        state = json.loads((path / STATE_JSON_FILE).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DisposeInputError(f"cannot read checkpoint state: {e}", file=path / STATE_JSON_FILE,
                                fix="resume from an older checkpoint of the run, or start a new --out") from None
    if not isinstance(state, dict) or not isinstance(state.get("step"), int):
        raise DisposeInputError("checkpoint state without its step", file=path / STATE_JSON_FILE,
                                fix="resume from an older checkpoint of the run, or start a new --out")
    if state.get("format_version") != FORMAT_VERSION:
        raise DisposeInputError(f"unsupported checkpoint format {state.get('format_version')!r}",
                                file=path / STATE_JSON_FILE, field="format_version",
                                fix=f"this dispose reads format {FORMAT_VERSION}")
    tensors = read_safetensors(path / STATE_TENSORS_FILE)
    config: dict = {}
    if (path / CONFIG_FILE).is_file():
        config = read_yaml(path / CONFIG_FILE)
    return CheckpointState(
        path=path, step=int(state["step"]), model_state=read_safetensors(path / MODEL_FILE),
        optimizer_state=decode_state(state["optimizer"], tensors),
        scheduler_state=decode_state(state["scheduler"], tensors),
        rng_state=decode_state(state["rng"], tensors), extra=decode_state(state["extra"], tensors),
        config=config)


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The newest complete checkpoint: the one ``latest`` names, else the highest step found."""
    directory = Path(directory)
    pointer = directory / LATEST_FILE
    if pointer.is_file():
        named = directory / pointer.read_text().strip()
        if (named / STATE_JSON_FILE).is_file():
            return named
    found = list_checkpoints(directory)
    return found[-1] if found else None


def load_latest(directory: str | Path) -> CheckpointState | None:
    """Read the newest checkpoint of ``directory`` that :func:`load_checkpoint` can read (None without any).
    Newer ones that cannot be read (damaged on disk after they were written) are moved aside, as
    ``.damaged-step_XXXXXXXX``, with a warning, so that the run's later saves, pruning and ``latest`` do not
    count them; when none can be read, the newest one's error is raised and nothing is moved."""
    directory = Path(directory)
    if latest_checkpoint(directory) is None:
        return None
    first_error: DisposeInputError | None = None
    damaged: list[Path] = []
    for path in reversed(list_checkpoints(directory)):  # newest first
        try:
            state = load_checkpoint(path)
        except DisposeInputError as e:
            first_error = first_error or e
            damaged.append(path)
            continue
        for bad in damaged:
            os.replace(bad, bad.with_name(f".damaged-{bad.name}"))
        if damaged:
            atomic_write_text(directory / LATEST_FILE, path.name + "\n")
            warnings.warn(f"{damaged[0]} cannot be read ({first_error}); resuming from {path.name}, the newest "
                          f"checkpoint that can (the steps after it are trained again; the damaged one is kept as "
                          f".damaged-{damaged[0].name})", stacklevel=2)
        return state
    raise first_error


def migrate_keys(state: Mapping[str, torch.Tensor], renames: Mapping[str, str] | None = None,
                 drop: Sequence[str] = ()) -> dict[str, torch.Tensor]:
    """Rename / drop state-dict keys by dotted prefix.

    A prefix ``p`` matches key ``k`` when ``k == p`` or ``k`` starts with ``p + "."``.
    Keys matching a ``drop`` prefix are removed; then the longest matching ``renames``
    prefix is replaced (one rename per key); renaming to ``""`` strips the prefix (e.g. ``{"module": ""}``
    for a state dict saved from a DDP wrapper).

    >>> sorted(migrate_keys({"model.enc.w": 1, "model.head.b": 2, "model.backbone.x": 3},
    ...                     {"model": "", "model.enc": "encoder"}, drop=["model.backbone"]))
    ['encoder.w', 'head.b']
    """
    renames = dict(renames or {})

    def matches(key: str, prefix: str) -> bool:
        return key == prefix or key.startswith(prefix + ".")

    out = {}
    for key, value in state.items():
        if any(matches(key, p) for p in drop):
            continue
        hits = [p for p in renames if matches(key, p)]
        if hits:
            p = max(hits, key=len)
            rest = key[len(p):]
            key = renames[p] + rest if renames[p] else rest[1:]
        out[key] = value
    return out


def _weights_file(path: Path) -> Path:
    if path.is_file():
        return path
    if (path / MODEL_FILE).is_file():
        return path / MODEL_FILE
    latest = latest_checkpoint(path) if path.is_dir() else None
    if latest is not None:
        return latest / MODEL_FILE
    raise DisposeInputError("no model weights found", file=path,
                            fix="pass a .safetensors file, a step_XXXXXXXX folder or a run's checkpoints folder")


def apply_weights(state: Mapping[str, torch.Tensor], model: torch.nn.Module, strict: bool = True,
                  source: str | Path | None = None) -> tuple[list[str], list[str]]:
    """:func:`dispose.weights.apply_weights` into the bare module of ``model`` (DDP-wrapped or not).

    With ``strict``, missing or unexpected keys raise, and the message tells how to migrate them.
    """
    return load_into(state, unwrap_model(model), strict, source=source,
                     fix="migrate old key names with renames={'old.prefix': 'new.prefix'} / drop=['prefix'], "
                         "or load with strict=False; or build the model with the config saved beside the weights")


def load_model_weights(path: str | Path, model: torch.nn.Module, strict: bool = True,
                       renames: Mapping[str, str] | None = None,
                       drop: Sequence[str] = ()) -> tuple[list[str], list[str]]:
    """Load weights into ``model`` (in place); returns ``(missing_keys, unexpected_keys)``.

    Args:
        path: a ``.safetensors`` file, a checkpoint directory, or a checkpoints folder (uses ``latest``).
        model: the target module (DDP-wrapped or not).
        strict: raise :class:`DisposeInputError` naming the missing / unexpected keys.
        renames / drop: key migration, see :func:`migrate_keys`.
    """
    file = _weights_file(Path(path))
    return apply_weights(migrate_keys(read_safetensors(file), renames, drop), model, strict, source=file)


def exported_config_path(weights_path: str | Path) -> Path:
    """The config YAML that :func:`export_weights` writes beside ``weights_path``."""
    return Path(weights_path).with_suffix(".yaml")


def export_weights(model: torch.nn.Module, config: Any, path: str | Path) -> Path:
    """Ship a small checkpoint: weights as ``path`` (.safetensors) + ``config`` as YAML beside it.

    Both files are written atomically. Returns the weights path.
    """
    path = Path(path)
    if path.suffix != ".safetensors":
        raise DisposeInputError("exported weights must end in .safetensors", file=path,
                                fix=f"use {path.with_suffix('.safetensors').name}")
    weights = model_state_dict(model)
    meta = {"config_class": f"{type(config).__module__}.{type(config).__qualname__}",
            "config": json.dumps(config_to_dict(config))}
    atomic_write(path, lambda tmp: safetensors.torch.save_file(weights, tmp, metadata=meta))
    save_config(config, exported_config_path(path))
    return path
