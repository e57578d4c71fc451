"""Which stage a config key belongs to, for ``dispose train STAGE --config`` errors.

The run configs of the two stages share their outline (``model``, ``data``, ``train``) but few of
their keys: a Stage II key in a Stage I config (or a whole Stage II ``model.yaml`` given as a run
config) is an unknown key whose closest match is some unrelated key of this stage ("decoder" ->
"decode"). :func:`other_stage_keys` lists, for one stage's run config, every key of the other
stage's run config that it lacks and the keys of either stage's model config given at its top level,
with what they are and the fix (:func:`dispose.configio.config_from_dict` shows them).
"""
from __future__ import annotations

import dataclasses
import functools
import typing

STAGES = ("stage1", "stage2")
_NAMES = {"stage1": "Stage I", "stage2": "Stage II"}


def _classes(stage: str) -> tuple[type, type]:
    """(run config, model config) of ``stage``."""
    if stage == "stage1":
        from dispose.assignment.config import Stage1Config
        from dispose.training.stage1 import Stage1TrainConfig
        return Stage1TrainConfig, Stage1Config
    from dispose.regression.model import Stage2Config
    from dispose.training.stage2 import Stage2TrainConfig
    return Stage2TrainConfig, Stage2Config


def key_paths(cls: type, prefix: str = "") -> set[str]:
    """Every dotted key path of the config dataclass ``cls`` (sections and their keys)."""
    out = set()
    types = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        out.add(path)
        if dataclasses.is_dataclass(types[f.name]):
            out |= key_paths(types[f.name], f"{path}.")
    return out


@functools.lru_cache(maxsize=None)
def other_stage_keys(stage: str) -> dict[str, tuple[str, str]]:
    """``{key path: (what it is, fix)}`` of the keys that ``stage``'s run config lacks and that belong to
    the other stage's run config, or to a model config (``model.yaml``) given in place of a run config."""
    other = STAGES[1 - STAGES.index(stage)]
    own_run, own_model = _classes(stage)
    other_run, other_model = _classes(other)
    own, theirs = key_paths(own_run), key_paths(other_run)
    this, that = _NAMES[stage], _NAMES[other]
    out = {}
    for path in sorted(theirs - own):
        parent = path.rpartition(".")[0]
        if not parent or parent in own:  # the first level where the configs part (deeper keys are not reached)
            out[path] = (f"a {that} setting (of `dispose train {other}`), not a {this} one",
                         f"this --config is for `dispose train {stage}`: give {that} settings to "
                         f"`dispose train {other} --config`")
    top = {f.name for f in dataclasses.fields(own_run)}
    for name in (f.name for f in dataclasses.fields(other_model)):
        if name not in top:
            out.setdefault(name, (f"a key of a {that} model config (the .yaml beside the weights of a "
                                  f"`dispose train {other}` run), not of a {this} run config",
                                  f"`dispose train {stage} --config` takes a {this} run config (model:, data:, "
                                  f"train: sections); pass {that} files to `dispose train {other}`"))
    for name in (f.name for f in dataclasses.fields(own_model)):
        if name not in top:
            out.setdefault(name, (f"a key of the {this} model config, which a run config holds under `model:` (the "
                                  ".yaml beside a checkpoint's weights is no run config)",
                                  "indent it under `model:`, or fine-tune a checkpoint with --init"))
    return out


__all__ = ["other_stage_keys", "key_paths", "STAGES"]
