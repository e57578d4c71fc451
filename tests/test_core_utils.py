"""Cross-cutting helpers: shape checks, typed config <-> YAML, atomic writes, the prediction file."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import ClassVar, Literal, Optional

import numpy as np
import pytest
import torch

from dispose.checks import check_shape
from dispose.configio import config_from_dict, config_to_dict, load_config, save_config
from dispose.errors import DisposeInputError, ShapeError
from dispose.fileio import atomic_write, atomic_write_text
from dispose.pipeline.output import FramePrediction, read_predictions, write_predictions


def test_check_shape_binds_letters():
    dims = {}
    check_shape(torch.zeros(5, 3, 3), "V 3 3", dims)
    check_shape(torch.zeros(5, 7, 2), "V N 2", dims)
    assert dims == {"V": 5, "N": 7}
    with pytest.raises(ShapeError, match="V=4 but V=5"):
        check_shape(torch.zeros(4, 3), "V 3", dims, "t")
    with pytest.raises(ShapeError, match="must have shape"):
        check_shape(torch.zeros(5, 2), "V 3", dims)
    check_shape(torch.zeros(2, 9, 5, 7, 2), "* N 2", dims)
    with pytest.raises(ShapeError, match="at least"):
        check_shape(torch.zeros(2), "* N 2", {})


@dataclass(frozen=True)
class _Inner:
    a: int = 1
    pair: tuple[float, float] = (0.5, 2.0)


@dataclass(frozen=True)
class _Outer:
    name: str = "x"
    inner: _Inner = field(default_factory=_Inner)
    flag: bool = False


def test_config_round_trip_and_unknown_keys(tmp_path):
    cfg = _Outer(name="y", inner=_Inner(a=3, pair=(1.0, 4.0)), flag=True)
    assert config_from_dict(_Outer, config_to_dict(cfg)) == cfg
    save_config(cfg, tmp_path / "c.yaml")
    assert load_config(_Outer, tmp_path / "c.yaml") == cfg
    assert config_from_dict(_Outer, {"inner": {"a": 9}}) == _Outer(inner=_Inner(a=9))
    with pytest.raises(DisposeInputError, match="typo"):
        config_from_dict(_Outer, {"typo": 1})
    (tmp_path / "bad.yaml").write_text("inner: {b: 2}\n")
    with pytest.raises(DisposeInputError, match="bad.yaml"):
        load_config(_Outer, tmp_path / "bad.yaml")


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write_text(p, "old")

    def boom(tmp):
        open(tmp, "w").write("half")
        raise RuntimeError("interrupted")
    with pytest.raises(RuntimeError):
        atomic_write(p, boom)
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["f.txt"]

    def disk_full(tmp):
        raise OSError(28, "No space left on device")  # as a write raises it: no file name
    with pytest.raises(OSError) as e:
        atomic_write(p, disk_full)
    assert e.value.filename == str(p) and e.value.errno == 28 and p.read_text() == "old"


def test_predictions_file_round_trip_with_missing_joints(tmp_path):
    poses = np.arange(2 * 15 * 3, dtype=np.float64).reshape(2, 15, 3)
    valid = np.ones((2, 15), bool)
    valid[1, 4] = False
    preds = [FramePrediction(7, poses, np.array([0.9, 0.4]), valid), FramePrediction.empty(8)]
    write_predictions(tmp_path / "p.json", preds, "test")
    doc = json.loads((tmp_path / "p.json").read_text())
    assert doc["units"] == "mm" and len(doc["joint_names"]) == 15
    assert doc["frames"][0]["people"][1]["joints"][4] is None
    back = read_predictions(tmp_path / "p.json")
    assert back[0].frame == 7 and np.allclose(back[0].poses[valid], poses[valid]) and not back[0].valid[1, 4]
    from dispose.pipeline.output import impute_missing_joints
    # a null joint comes back filled as the methods fill it (so metrics match in-process ones), not at 0
    assert np.allclose(back[0].poses, impute_missing_joints(poses, valid))
    assert np.linalg.norm(back[0].poses[1, 4]) > 100
    assert back[1].poses.shape == (0, 15, 3)
    doc["version"] = 99
    (tmp_path / "q.json").write_text(json.dumps(doc))
    with pytest.raises(DisposeInputError, match="version"):
        read_predictions(tmp_path / "q.json")
    good = json.loads((tmp_path / "p.json").read_text())
    twice = {**good, "frames": good["frames"] + good["frames"][:1]}
    nan_score = json.loads(json.dumps(good))
    nan_score["frames"][0]["people"][0]["score"] = float("nan")
    for bad, match in (([1], "not a dispose predictions file"), ({"format": "dispose.predictions"}, "frames"),
                       ({**good, "version": "1"}, "unsupported version '1'"), (twice, "frame 7 appears twice"),
                       (nan_score, "finite numeric"), ({**good, "frames": [{"frame": 1}]}, "people"),
                       ({**good, "frames": [{"frame": "a", "people": []}]}, "integer")):
        (tmp_path / "r.json").write_text(json.dumps(bad))
        with pytest.raises(DisposeInputError, match=match):
            read_predictions(tmp_path / "r.json")


def test_single_view_completions_are_stored_apart_and_read_back(tmp_path):
    poses = np.arange(15 * 3, dtype=np.float64).reshape(1, 15, 3) * 10
    valid, completed = np.ones((1, 15), bool), np.zeros((1, 15), bool)
    valid[0, 4:6] = False
    completed[0, 4] = True  # joint 4: seen in one camera, placed on its ray; joint 5: seen by none
    write_predictions(tmp_path / "p.json", [FramePrediction(0, poses, np.ones(1), valid, completed=completed)], "t")
    person = json.loads((tmp_path / "p.json").read_text())["frames"][0]["people"][0]
    assert person["joints"][4] is None and person["joints"][5] is None  # joints: triangulated only
    assert person["completed"][4] == list(poses[0, 4]) and sum(x is not None for x in person["completed"]) == 1
    back = read_predictions(tmp_path / "p.json")[0]
    assert np.allclose(back.poses[0, :5], poses[0, :5]) and back.completed[0].tolist() == completed[0].tolist()
    assert not back.valid[0, 4] and not np.allclose(back.poses[0, 5], poses[0, 5])  # 5 imputed from the mean pose
    person["completed"][3] = [0, 0, 0]  # a triangulated joint cannot be a completion too
    (tmp_path / "q.json").write_text(json.dumps({**json.loads((tmp_path / "p.json").read_text()),
                                                 "frames": [{"frame": 0, "people": [person]}]}))
    with pytest.raises(DisposeInputError, match="both in joints and in completed"):
        read_predictions(tmp_path / "q.json")


@pytest.mark.parametrize("method", ["mvpose", "compose+stage2"])
def test_the_file_keeps_every_joint_the_cameras_saw(tmp_path, method):
    """Read back, a prediction equals the in-process one on every triangulated and single-view joint."""
    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.pipeline.methods import make_method
    from dispose.pipeline.run import run_method
    frames = generate_frames(SceneConfig(num_people=(3, 4), num_views=3, seed=1), 8)
    preds, _ = run_method(make_method(method), frames, progress=False)
    assert sum(int(p.completed.sum()) for p in preds) > 5  # the scene has single-view joints
    write_predictions(tmp_path / "p.json", preds, method)
    for p, q in zip(preds, read_predictions(tmp_path / "p.json")):
        seen = p.valid | p.completed
        assert not (p.valid & p.completed).any()
        assert (q.valid == p.valid).all() and (q.completed == p.completed).all()
        np.testing.assert_allclose(q.poses[seen], p.poses[seen], atol=0.006)  # the file rounds to 0.01 mm


def test_torch_threads_restores_the_callers_setting():
    from dispose.threads import torch_threads
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    for unchanged in (None, 0):
        with torch_threads(unchanged):
            assert torch.get_num_threads() == before


def test_check_equal_fields_names_the_field_and_fix():
    import pytest

    from dispose.checks import check_equal_fields
    from dispose.errors import DisposeInputError
    check_equal_fields("a.width", 4, "b.width", 4, "make them equal")
    with pytest.raises(DisposeInputError, match=r"a\.width=4 but b\.width=8.*make them equal"):
        check_equal_fields("a.width", 4, "b.width", 8, "make them equal")


def test_check_choice_returns_the_value_or_names_field_and_choices():
    import pytest

    from dispose.checks import check_choice
    from dispose.errors import DisposeInputError
    assert check_choice("b", ("a", "b"), "mode") == "b"
    with pytest.raises(DisposeInputError, match=r"field 'cfg.mode': unknown mode 'c'.*use one of \['a', 'b'\]"):
        check_choice("c", ("a", "b"), "cfg.mode", "mode")


def test_map_tensors_rebuilds_containers_and_routes_objects_with_to():
    import dataclasses
    from typing import NamedTuple

    from dispose.nested import map_tensors

    class Pair(NamedTuple):
        a: torch.Tensor
        b: list

    @dataclasses.dataclass(frozen=True)
    class Box:
        x: torch.Tensor
        n: int

    class Movable:
        def to(self, where):
            return ("moved", where)

    x = torch.ones(2)
    obj = {"p": Pair(x, [x, "s"]), "box": Box(x, 3), "m": Movable(), "cls": Box}
    out = map_tensors(obj, lambda t: t * 2, lambda o: o.to("dev"))
    assert torch.equal(out["p"].a, 2 * x) and torch.equal(out["p"].b[0], 2 * x) and out["p"].b[1] == "s"
    assert isinstance(out["box"], Box) and torch.equal(out["box"].x, 2 * x) and out["box"].n == 3
    assert out["m"] == ("moved", "dev") and out["cls"] is Box and torch.equal(x, torch.ones(2))
    assert isinstance(map_tensors(Movable(), lambda t: t), Movable)  # no object hook: returned as is


def test_weights_read_and_apply_errors_name_file_and_keys(tmp_path):
    import safetensors.torch
    import torch

    from dispose.weights import apply_weights, read_safetensors

    net = torch.nn.Linear(3, 2)
    path = tmp_path / "w.safetensors"
    safetensors.torch.save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path))
    state = read_safetensors(path)
    other = torch.nn.Linear(3, 2)
    assert apply_weights(state, other, source=path) == ([], [])
    assert torch.equal(other.weight, net.weight)
    with pytest.raises(DisposeInputError, match="weights file not found"):
        read_safetensors(tmp_path / "missing.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(DisposeInputError, match="bad.safetensors"):
        read_safetensors(tmp_path / "bad.safetensors")
    with pytest.raises(DisposeInputError, match=r"shape mismatch: bias \(2,\) vs model \(4,\), weight \(2, 3\) vs model \(4, 3\)"):
        apply_weights(state, torch.nn.Linear(3, 4), source=path)
    with pytest.raises(DisposeInputError, match=r"missing keys \[bias\]"):
        apply_weights({"weight": state["weight"]}, torch.nn.Linear(3, 2), source=path)
    assert apply_weights({"weight": state["weight"]}, torch.nn.Linear(3, 2), strict=False) == (["bias"], [])


@dataclass(frozen=True)
class _Typed:
    steps: int = 3
    rate: float = 0.5
    on: bool = False
    pair: tuple[float, float] = (0.0, 1.0)
    sizes: tuple[int, ...] = (1,)
    modes: tuple[tuple[str, str], ...] = (("a", "b"),)
    limit: Optional[int] = None
    kind: Literal["x", "y"] = "x"
    inner: _Inner = field(default_factory=_Inner)


def test_config_from_dict_converts_yaml_values_to_the_annotations():
    cfg = config_from_dict(_Typed, {"rate": 2, "pair": [1, 2], "sizes": [4, 5], "modes": [["c", "d"]], "limit": 7,
                                    "kind": "y", "inner": {"pair": [3, 4]}})
    assert cfg == _Typed(rate=2.0, pair=(1.0, 2.0), sizes=(4, 5), modes=(("c", "d"),), limit=7, kind="y",
                         inner=_Inner(pair=(3.0, 4.0)))
    assert type(cfg.rate) is float and type(cfg.pair[0]) is float and type(cfg.modes[0]) is tuple
    assert config_from_dict(_Typed, {"limit": None, "rate": "1e-4"}) == _Typed(rate=1e-4)  # PyYAML: 1e-4 is a str


@pytest.mark.parametrize("data, path, expected", [
    ({"steps": "ten"}, "steps", "an integer"),
    ({"steps": True}, "steps", "an integer"),  # bool is a subclass of int, not a config int
    ({"steps": 2.0}, "steps", "an integer"),
    ({"steps": None}, "steps", "an integer"),
    ({"rate": "fast"}, "rate", "a number"),
    ({"rate": False}, "rate", "a number"),
    ({"on": 1}, "on", "true or false"),
    ({"on": "yes please"}, "on", "true or false"),
    ({"pair": [1]}, "pair", "a list of 2 numbers"),
    ({"pair": 1.0}, "pair", "a list of 2 numbers"),
    ({"sizes": [1, "2"]}, "sizes", "a list of integers"),
    ({"modes": [["a"]]}, "modes", "a list of lists of 2 strings"),
    ({"limit": "none"}, "limit", "an integer or null"),
    ({"kind": "z"}, "kind", "one of ['x', 'y']"),
    ({"inner": {"a": "1"}}, "inner.a", "an integer"),
    ({"inner": 5}, "inner", "mapping"),
])
def test_config_from_dict_names_key_path_value_and_type(data, path, expected):
    with pytest.raises(DisposeInputError) as info:
        config_from_dict(_Typed, data, "run")
    assert info.value.field == f"run.{path}" and expected in str(info.value) and info.value.fix


def test_load_config_type_errors_name_file_and_key(tmp_path):
    from dispose.training.loop import TrainConfig
    (tmp_path / "t.yaml").write_text('max_steps: "ten"\n')
    with pytest.raises(DisposeInputError, match=r"t\.yaml.*'ten'.*e\.g\. max_steps: 25000") as info:
        load_config(TrainConfig, tmp_path / "t.yaml")
    assert info.value.field == "max_steps" and info.value.file == str(tmp_path / "t.yaml")
    (tmp_path / "z.yaml").write_text("max_steps: 0\n")  # a __post_init__ check also names the file
    with pytest.raises(DisposeInputError, match=r"z\.yaml.*max_steps must be >= 1") as info:
        load_config(TrainConfig, tmp_path / "z.yaml")
    assert info.value.field == "train.max_steps"


def test_every_shipped_config_loads():
    from pathlib import Path

    import dispose
    from dispose.assignment.config import Stage1Config
    from dispose.cli.train_config import load_overrides
    from dispose.regression.model import Stage2Config
    from dispose.training.stage1 import Stage1TrainConfig
    from dispose.training.stage2 import Stage2TrainConfig
    package = Path(dispose.__file__).resolve().parent
    checkpoints = sorted((package / "checkpoints").glob("*/*.yaml"))
    presets = sorted((package.parents[1] / "configs").glob("*.yaml"))
    assert len(checkpoints) >= 2 and len(presets) >= 3
    for path in checkpoints:
        cls = {"stage1": Stage1Config, "stage2": Stage2Config}[path.parent.name]
        cfg = load_config(cls, path)
        assert config_from_dict(cls, config_to_dict(cfg)) == cfg
    for path in presets:
        cls = {"stage1": Stage1TrainConfig, "stage2": Stage2TrainConfig}[path.name.split("_")[0]]
        cfg = load_overrides(cls, str(path))
        assert config_from_dict(cls, config_to_dict(cfg)) == cfg


@pytest.mark.parametrize("text, where", [
    ("model:\n  decode: [1\n train: x\n", "line 3, column 7"),
    ("a: b: c\n", "line 1, column 5"),
    ("model:\n  a: 1\n b: 2\n", "line 3, column 2"),
    ("\tx: 1\n", "line 1, column 1"),
])
def test_malformed_yaml_is_one_line_naming_file_line_and_column(tmp_path, text, where):
    from dispose.configio import read_yaml
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(DisposeInputError) as info:
        read_yaml(tmp_path / "c.yaml", field="--config")
    message = str(info.value)
    assert "\n" not in message and "<unicode string>" not in message
    assert message.startswith(f"{tmp_path / 'c.yaml'}: field '--config': invalid YAML at {where}: ")
    assert info.value.fix
    with pytest.raises(DisposeInputError, match=where):  # load_config reads it the same way
        load_config(_Outer, tmp_path / "c.yaml")


def test_read_yaml_names_a_missing_file_a_folder_and_a_non_mapping_with_a_fix(tmp_path):
    from dispose.configio import read_yaml
    cases = [(tmp_path / "nothere.yaml", "config file not found"), (tmp_path, "is a folder")]
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    cases.append((tmp_path / "list.yaml", "must be a YAML mapping, got list"))
    for path, message in cases:
        with pytest.raises(DisposeInputError, match=message) as info:
            read_yaml(path, field="--config")
        assert info.value.field == "--config" and info.value.fix and info.value.file == str(path)
    (tmp_path / "empty.yaml").write_text("")
    assert read_yaml(tmp_path / "empty.yaml") == {}
    assert read_yaml(tmp_path / "list.yaml", mapping=False) == [1, 2]


def test_a_key_of_the_other_stage_is_named_as_such():
    """A Stage II key in a Stage I run config (or the reverse), or a model config given as a run config,
    says which config the key belongs to instead of only suggesting a near key of this one."""
    from dispose.training.stage1 import Stage1TrainConfig
    from dispose.training.stage2 import Stage2TrainConfig
    cases = [(Stage1TrainConfig, {"model": {"decoder": {}}}, "'model.decoder' is a Stage II setting",
              "dispose train stage2 --config", "did you mean 'decode'"),
             (Stage2TrainConfig, {"model": {"denoiser": {}}}, "'model.denoiser' is a Stage I setting",
              "dispose train stage1 --config", "did you mean 'encoder'"),
             (Stage2TrainConfig, {"data": {"people": [1, 2]}}, "'data.people' is a Stage I setting", "stage1", ""),
             (Stage1TrainConfig, {"encoder": {}, "decoder": {}}, "'decoder' is a key of a Stage II model config",
              "takes a Stage I run config", ""),
             (Stage1TrainConfig, {"denoiser": {}}, "'denoiser' is a key of the Stage I model config",
              "indent it under `model:`", "")]
    for cls, data, message, fix, guess in cases:
        with pytest.raises(DisposeInputError) as info:
            config_from_dict(cls, data, file="c.yaml")
        assert message in info.value.message and fix in info.value.fix and guess in info.value.fix, data
        assert "valid keys here" in info.value.fix
    with pytest.raises(DisposeInputError, match="did you mean 'decode'") as info:  # a typo stays a typo
        config_from_dict(Stage1TrainConfig, {"model": {"decod": {}}})
    assert "Stage II" not in str(info.value)
    with pytest.raises(DisposeInputError) as info:  # the guess is about the key the message names
        config_from_dict(Stage1TrainConfig, {"model": {"denoisr": {}, "decoder": {}}})
    assert "'model.decoder' is a Stage II setting" in info.value.message and "did you mean 'decode'" in info.value.fix


def test_a_character_yaml_refuses_is_one_line(tmp_path):
    from dispose.configio import read_yaml
    (tmp_path / "c.yaml").write_text("a: \x07b\n")
    with pytest.raises(DisposeInputError, match="character U\\+0007 at position 3") as info:
        read_yaml(tmp_path / "c.yaml", field="--config")
    assert "<unicode string>" not in str(info.value) and "\n" not in str(info.value)


def test_the_other_stage_keys_follow_the_configs():
    """Every key of one stage's run config that the other lacks is named, at the level where they part."""
    from dispose.training.config_keys import key_paths, other_stage_keys
    from dispose.training.stage1 import Stage1TrainConfig
    from dispose.training.stage2 import Stage2TrainConfig
    one, two = key_paths(Stage1TrainConfig), key_paths(Stage2TrainConfig)
    for stage, own, other in (("stage1", one, two), ("stage2", two, one)):
        named = other_stage_keys(stage)
        assert not set(named) & own
        assert {k for k in other - own if k.rpartition(".")[0] in own or "." not in k} <= set(named)


@dataclass(frozen=True)
class _Renamed:
    RETIRED_KEYS: ClassVar[tuple[str, ...]] = ("old",)
    a: int = 1


def test_retired_keys_of_older_files_are_dropped_others_refused():
    assert config_from_dict(_Renamed, {"old": 4.0, "a": 2}) == _Renamed(a=2)
    with pytest.raises(DisposeInputError, match="olde"):
        config_from_dict(_Renamed, {"olde": 4.0})
    # the shipped Stage I checkpoint of before 2026-12-25 held two such keys
    from dispose.assignment.node_features import NodeFeatureConfig
    from dispose.solvers.compose import ComposeConfig
    assert config_from_dict(NodeFeatureConfig, {"render_stride": 4.0, "render_sigma": 2.0}) == NodeFeatureConfig()
    assert config_from_dict(ComposeConfig, {"triangulation_threshold": 0.3}) == ComposeConfig()


def test_read_json_takes_a_bom_and_refuses_utf16_and_keys_given_twice(tmp_path):
    from dispose.fileio import read_json
    p = tmp_path / "c.json"
    p.write_bytes(b"\xef\xbb\xbf" + b'{"a": 1}')  # Windows editors write a byte-order mark
    assert read_json(p, fix="x") == {"a": 1}
    p.write_bytes('{"a": 1}'.encode("utf-16"))
    with pytest.raises(DisposeInputError, match="UTF-16") as e:
        read_json(p, fix="x")
    assert e.value.fix == "save it as UTF-8"
    p.write_text('{"cameras": {"0": {"t": [1, 2, 3], "t": [4, 5, 6]}}}')  # json would keep the last one silently
    with pytest.raises(DisposeInputError, match="'t' twice") as e:
        read_json(p, fix="x")
    assert e.value.field == "t"
    p.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(DisposeInputError, match="not UTF-8"):
        read_json(p, fix="x")
    p.write_text("{oops")
    with pytest.raises(DisposeInputError, match="not valid JSON") as e:
        read_json(p, fix="write JSON")
    assert e.value.fix == "write JSON"


def test_read_predictions_refuses_other_units_and_joint_orders(tmp_path):
    p = tmp_path / "p.json"
    write_predictions(p, [FramePrediction.empty(0)], "m")
    doc = json.loads(p.read_text())
    for key, value in (("units", "m"), ("joint_names", doc["joint_names"][::-1])):
        (tmp_path / "bad.json").write_text(json.dumps({**doc, key: value}))
        with pytest.raises(DisposeInputError) as e:
            read_predictions(tmp_path / "bad.json")
        assert e.value.field == key


def test_a_filesystem_without_locks_warns_and_goes_on(tmp_path, monkeypatch):
    import errno
    import fcntl

    from dispose.fileio import lock_folder, unlock

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")
    monkeypatch.setattr(fcntl, "flock", no_flock)
    with pytest.warns(UserWarning, match="cannot lock files"):
        fd = lock_folder(tmp_path, "busy", "--out", "wait")
    unlock(fd)

    def denied(fd, op):
        raise OSError(errno.EACCES, "Permission denied")
    monkeypatch.setattr(fcntl, "flock", denied)
    with pytest.raises(PermissionError):
        lock_folder(tmp_path, "busy", "--out", "wait")


def test_the_package_imports_without_fcntl_and_locks_with_msvcrt(tmp_path, monkeypatch):
    """Windows has no fcntl: the package still imports, and the folder lock uses msvcrt.locking there
    (simulated: a fake msvcrt whose second lock of a file fails as Windows' does, with EACCES)."""
    import errno
    import subprocess
    import sys
    import types

    import dispose.fileio as fileio
    from dispose.fileio import lock_folder, unlock

    code = "import sys; sys.modules['fcntl'] = None; import dispose.fileio, dispose.cli.main; print(dispose.fileio.fcntl)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "None"

    held: dict[int, str] = {}

    def locking(fd, mode, nbytes):
        assert (mode, nbytes) == (fake.LK_NBLCK, 1)
        name = os.path.realpath(f"/proc/self/fd/{fd}")
        if name in held.values():
            raise OSError(errno.EACCES, "Permission denied")
        held[fd] = name
    fake = types.SimpleNamespace(LK_NBLCK=2, locking=locking)
    monkeypatch.setattr(fileio, "fcntl", None)
    monkeypatch.setitem(sys.modules, "msvcrt", fake)
    fd = lock_folder(tmp_path, "busy", "--out", "wait for it")
    with pytest.raises(DisposeInputError, match="busy"):
        lock_folder(tmp_path, "busy", "--out", "wait for it")
    unlock(fd)


@pytest.mark.parametrize("windows", [False, True])
def test_unlock_and_remove_releases_and_deletes_the_lock(tmp_path, monkeypatch, windows):
    """Windows cannot delete an open file: there the lock is released before its file is deleted."""
    import dispose.fileio as fileio
    from dispose.fileio import LOCK_FILE, lock_folder, unlock_and_remove
    fd = lock_folder(tmp_path, "busy", "--out", "wait")
    monkeypatch.setattr(fileio, "WINDOWS", windows)
    unlock_and_remove(tmp_path, fd)
    assert not (tmp_path / LOCK_FILE).exists()
    with pytest.raises(OSError):
        os.fstat(fd)  # closed
    unlock_and_remove(tmp_path, None)  # nothing held, nothing there: no error


def test_default_data_root_looks_above_the_cwd_and_this_checkout(tmp_path, monkeypatch):
    from pathlib import Path

    import dispose.data.paths as paths
    monkeypatch.delenv(paths.DATA_ENV_VAR, raising=False)
    (tmp_path / "shared" / "data").mkdir(parents=True)
    (tmp_path / "work" / "sub").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "work" / "sub")
    assert paths.default_data_root() == tmp_path / "shared" / "data"
    # an installed package (no pyproject.toml three folders up): nothing above it counts, only the cwd
    site = tmp_path / "venv" / "lib" / "python3" / "site-packages" / "dispose" / "data"
    site.mkdir(parents=True)
    (tmp_path / "venv" / "shared" / "data").mkdir(parents=True)  # an unrelated shared/data above site-packages
    monkeypatch.setattr(paths, "__file__", str(site / "paths.py"))
    monkeypatch.chdir("/")
    assert paths.default_data_root() == Path("../shared/data")
    checkout = tmp_path / "repo" / "src" / "dispose" / "data"  # a source checkout: above it counts
    checkout.mkdir(parents=True)
    (tmp_path / "repo" / "pyproject.toml").write_text("")
    monkeypatch.setattr(paths, "__file__", str(checkout / "paths.py"))
    assert paths.default_data_root() == tmp_path / "shared" / "data"
    monkeypatch.setenv(paths.DATA_ENV_VAR, str(tmp_path / "elsewhere"))
    assert paths.default_data_root() == tmp_path / "elsewhere"
