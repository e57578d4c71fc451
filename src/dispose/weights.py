"""Model weights on disk: reading a ``.safetensors`` file and copying it into a module, with clear errors.

One place for both, used by the shipped-checkpoint loaders (Stage I and II) and by training
checkpoints: a corrupt file, a missing key or a shape that does not fit the model is a
:class:`~dispose.errors.DisposeInputError` naming the file and the keys, never a torch traceback.
``safetensors`` and ``torch`` are imported lazily, so the CLI's ``--help`` stays light.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from dispose.errors import DisposeInputError

if TYPE_CHECKING:  # pragma: no cover
    import torch

MAX_KEYS_SHOWN = 10  # ours: how many key names an error message lists before "... and N more"


DAMAGED_FIX = "copy or export the weights again: an interrupted copy or download leaves a file cut short"


def _damaged_text(error: Exception) -> str:
    return f"cannot read weights: the file is damaged or not a .safetensors file ({error})"


def read_safetensors(path: str | Path, fix: str = "point to a .safetensors file written by dispose",
                     field: str | None = None) -> dict[str, torch.Tensor]:
    """All tensors of a ``.safetensors`` file (on the CPU). ``field``: the flag that named it (in the errors)."""
    import safetensors.torch

    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("weights file not found", file=path, field=field, fix=fix)
    try:
        return safetensors.torch.load_file(str(path))
    except Exception as e:  # safetensors raises its own (unexported) error types on corrupt files
        raise DisposeInputError(_damaged_text(e), file=path, field=field, fix=fix) from None


def check_safetensors(path: str | Path, field: str | None = None, fix: str = DAMAGED_FIX) -> Path:
    """``path`` if it is a whole ``.safetensors`` file: its header is read and must describe exactly the
    file's bytes (a truncated copy fails), without loading the tensors. ``field``: the flag that named it."""
    import safetensors

    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("weights file not found", file=path, field=field, fix="check the path")
    try:
        with safetensors.safe_open(str(path), framework="pt"):
            pass
    except Exception as e:  # SafetensorError (not exported by every version), OSError
        raise DisposeInputError(_damaged_text(e), file=path, field=field, fix=fix) from None
    return path


def key_list(keys: Sequence[str]) -> str:
    """``keys`` sorted and comma-joined, at most :data:`MAX_KEYS_SHOWN` of them."""
    keys = sorted(keys)
    shown = ", ".join(keys[:MAX_KEYS_SHOWN])
    return shown + (f" ... and {len(keys) - MAX_KEYS_SHOWN} more" if len(keys) > MAX_KEYS_SHOWN else "")


def apply_weights(state: Mapping[str, torch.Tensor], module: torch.nn.Module, strict: bool = True,
                  source: str | Path | None = None,
                  fix: str = "build the model with the config saved beside the weights") -> tuple[list[str], list[str]]:
    """Copy a state dict into ``module`` (in place); returns ``(missing_keys, unexpected_keys)``.

    Shape mismatches always raise :class:`DisposeInputError`, naming the keys and both shapes;
    with ``strict`` missing or unexpected keys raise too, naming them. ``source`` (the file the
    weights came from) and ``fix`` are put in the message. ``module`` must be the bare module
    (not a DDP wrapper).
    """
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    bad_shape = [f"{k} {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
                 for k in own if k in state and state[k].shape != own[k].shape]
    if bad_shape:
        raise DisposeInputError(f"weights do not fit the model, shape mismatch: {key_list(bad_shape)}",
                                file=source, fix=fix)
    if strict and (missing or unexpected):
        raise DisposeInputError(
            f"weights do not match the model: missing keys [{key_list(missing)}], "
            f"unexpected keys [{key_list(unexpected)}]", file=source, fix=fix)
    module.load_state_dict({k: v for k, v in state.items() if k in own}, strict=False)
    return missing, unexpected
