"""Checkpoints: lossless round trips, atomic saves, pruning, key migration, clear errors."""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest
import safetensors.torch
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dispose.configio import load_config
from dispose.errors import DisposeInputError
from dispose.training import checkpoint as ckpt
from dispose.training.schedule import OptimConfig, make_optimizer, make_scheduler
from dispose.training.seeding import capture_rng_state, restore_rng_state


@dataclass(frozen=True)
class _RunConfig:
    width: int = 8
    name: str = "tiny"
    optim: OptimConfig = OptimConfig()


def _net(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))


def _adam_steps(net, opt, sched, n: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for _ in range(n):
        x = torch.randn(4, 3, generator=g)
        opt.zero_grad()
        net(x).pow(2).mean().backward()
        opt.step()
        sched.step()


def _trained(n: int = 3):
    net = _net()
    opt = make_optimizer(net.parameters(), OptimConfig(warmup_steps=2))
    sched = make_scheduler(opt, OptimConfig(warmup_steps=2), 10)
    _adam_steps(net, opt, sched, n, seed=1)
    return net, opt, sched


def test_round_trip_continues_identically(tmp_path):
    """Oracle: continuing a restored optimiser / scheduler gives the same weights as never stopping."""
    net, opt, sched = _trained()
    path = ckpt.save_checkpoint(tmp_path, 3, net, opt, sched, _RunConfig(), {"best": 0.5, "counts": (1, 2)})
    assert path.name == "step_00000003" and (tmp_path / "latest").read_text().strip() == path.name
    state = ckpt.load_latest(tmp_path)
    assert state.step == 3 and state.extra == {"best": 0.5, "counts": (1, 2)}
    assert state.config == {"width": 8, "name": "tiny", "optim": state.config["optim"]}
    assert load_config(_RunConfig, path / "config.yaml") == _RunConfig()

    net2 = _net(seed=5)
    opt2 = make_optimizer(net2.parameters(), OptimConfig(warmup_steps=2))
    sched2 = make_scheduler(opt2, OptimConfig(warmup_steps=2), 10)
    ckpt.apply_weights(state.model_state, net2)
    opt2.load_state_dict(state.optimizer_state)
    sched2.load_state_dict(state.scheduler_state)
    _adam_steps(net, opt, sched, 2, seed=7)
    _adam_steps(net2, opt2, sched2, 2, seed=7)
    for a, b in zip(net.state_dict().values(), net2.state_dict().values()):
        assert torch.equal(a, b)
    assert opt.param_groups[0]["lr"] == opt2.param_groups[0]["lr"]


def test_no_pickle_files(tmp_path):
    net, opt, sched = _trained()
    path = ckpt.save_checkpoint(tmp_path, 1, net, opt, sched, _RunConfig())
    assert sorted(p.name for p in path.iterdir()) == ["config.yaml", "model.safetensors", "state.json",
                                                      "state.safetensors"]
    json.loads((path / "state.json").read_text())
    assert set(safetensors.torch.load_file(str(path / "model.safetensors"))) == set(net.state_dict())


def test_rng_state_round_trip(tmp_path):
    torch.manual_seed(3)
    np.random.seed(4)
    net = _net()
    ckpt.save_checkpoint(tmp_path, 1, net)
    expected = (torch.rand(3), np.random.rand(3))
    restore_rng_state(ckpt.load_latest(tmp_path).rng_state)
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    restore_rng_state(capture_rng_state())  # a no-op round trip in memory


_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**40, 2**40), st.floats(allow_nan=False),
                  st.text(max_size=5), st.builds(lambda n: torch.arange(n, dtype=torch.float64), st.integers(0, 4)),
                  st.builds(lambda n: np.arange(n, dtype=np.uint32), st.integers(0, 4)))
_tree = st.recursive(_leaf, lambda kids: st.one_of(
    st.lists(kids, max_size=3), st.tuples(kids, kids),
    st.dictionaries(st.one_of(st.integers(0, 9), st.text("ab", max_size=3)), kids, max_size=3)), max_leaves=12)


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


@settings(max_examples=60, deadline=None)
@given(_tree)
def test_state_encoding_is_lossless(tree):
    tensors: dict = {}
    encoded = json.loads(json.dumps(ckpt.encode_state(tree, "x", tensors)))
    assert _same(ckpt.decode_state(encoded, tensors), tree)


def test_encoding_rejects_unknown_objects():
    with pytest.raises(TypeError, match="'x.a'"):
        ckpt.encode_state({"a": object()}, "x", {})


def test_keep_last_and_latest(tmp_path):
    net = _net()
    for step in (10, 20, 30, 40):
        ckpt.save_checkpoint(tmp_path, step, net, keep_last=2)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["step_00000030", "step_00000040"]
    assert ckpt.load_latest(tmp_path).step == 40
    (tmp_path / "latest").write_text("step_00000099\n")  # dangling pointer: fall back to the newest
    assert ckpt.latest_checkpoint(tmp_path).name == "step_00000040"
    ckpt.save_checkpoint(tmp_path, 40, net, extra={"again": True})  # re-saving a step replaces it
    assert ckpt.load_latest(tmp_path).extra == {"again": True}
    assert ckpt.load_latest(tmp_path / "nothing") is None


def test_a_damaged_latest_checkpoint_resumes_from_the_one_before(tmp_path):
    """A checkpoint damaged on disk after it was written (a truncated file) blocked --resume; the newest readable
    one is taken instead, with a warning, and the damaged one is moved aside, so that the run's next saves and
    pruning (keep_last) do not keep it as the newest and delete the good ones; with none readable, an error."""
    net = _net()
    for step in (10, 20):
        ckpt.save_checkpoint(tmp_path, step, net, extra={"step": step})
    model = tmp_path / "step_00000020" / ckpt.MODEL_FILE
    model.write_bytes(model.read_bytes()[:100])
    with pytest.warns(UserWarning, match="step_00000020 cannot be read .* resuming from step_00000010"):
        assert ckpt.load_latest(tmp_path).step == 10
    assert (tmp_path / ".damaged-step_00000020").is_dir() and not (tmp_path / "step_00000020").exists()
    ckpt.save_checkpoint(tmp_path, 15, net, keep_last=1)  # the resumed run saves and prunes
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["step_00000015"]
    assert ckpt.load_latest(tmp_path).step == 15
    (tmp_path / "step_00000015" / ckpt.STATE_JSON_FILE).write_text('{"format_version": 1}')  # no step
    with pytest.raises(DisposeInputError, match="without its step"):
        ckpt.load_latest(tmp_path)
    assert (tmp_path / "step_00000015").is_dir()  # nothing readable: nothing moved
    (tmp_path / "step_00000015" / ckpt.STATE_JSON_FILE).write_text("{broken")
    with pytest.raises(DisposeInputError, match="cannot read checkpoint state"):
        ckpt.load_latest(tmp_path)


def test_interrupted_save_leaves_previous_checkpoint(tmp_path, monkeypatch):
    net = _net()
    ckpt.save_checkpoint(tmp_path, 1, net, extra={"v": 1})
    real = safetensors.torch.save_file

    def failing(tensors, filename, metadata=None):
        if filename.endswith("state.safetensors"):
            raise KeyboardInterrupt
        real(tensors, filename, metadata=metadata)

    monkeypatch.setattr(safetensors.torch, "save_file", failing)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_checkpoint(tmp_path, 2, net)
    monkeypatch.setattr(safetensors.torch, "save_file", real)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest", "step_00000001"]
    assert ckpt.load_latest(tmp_path).extra == {"v": 1}
    (tmp_path / ".tmp-step_00000003-x").mkdir()  # a stale temp dir from a killed process is ignored
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["step_00000001"]


def test_load_model_weights_paths_and_strictness(tmp_path):
    net, opt, sched = _trained()
    path = ckpt.save_checkpoint(tmp_path / "ck", 3, net, opt, sched)
    for source in (path / "model.safetensors", path, tmp_path / "ck"):
        other = _net(seed=9)
        assert ckpt.load_model_weights(source, other) == ([], [])
        assert torch.equal(other[0].weight, net[0].weight)
    bigger = torch.nn.Sequential(*_net(), torch.nn.Linear(1, 1))
    with pytest.raises(DisposeInputError, match=r"missing keys \[3.bias, 3.weight\], unexpected keys \[\]"):
        ckpt.load_model_weights(path, bigger)
    assert ckpt.load_model_weights(path, bigger, strict=False) == (["3.weight", "3.bias"], [])
    wrong = torch.nn.Sequential(torch.nn.Linear(3, 5), torch.nn.ReLU(), torch.nn.Linear(5, 1))
    with pytest.raises(DisposeInputError, match=r"shape mismatch: 0.bias \(8,\) vs model \(5,\)"):
        ckpt.load_model_weights(path, wrong)
    with pytest.raises(DisposeInputError, match="no model weights"):
        ckpt.load_model_weights(tmp_path / "missing", net)


def test_key_migration_in_loader(tmp_path):
    old = {"model.enc.weight": torch.ones(2, 2), "model.enc.bias": torch.zeros(2), "backbone.w": torch.ones(1)}
    safetensors.torch.save_file(old, str(tmp_path / "old.safetensors"))

    class New(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = torch.nn.Linear(2, 2)

    net = New()
    with pytest.raises(DisposeInputError, match="unexpected keys") as err:
        ckpt.load_model_weights(tmp_path / "old.safetensors", net)
    assert "renames=" in str(err.value) and "old.safetensors" in str(err.value)
    ckpt.load_model_weights(tmp_path / "old.safetensors", net, renames={"model.enc": "encoder"}, drop=["backbone"])
    assert torch.equal(net.encoder.weight, torch.ones(2, 2))
    assert list(ckpt.migrate_keys({"module.a.b": 1}, {"module": ""})) == ["a.b"]
    assert list(ckpt.migrate_keys({"encx.w": 1}, {"enc": "e"})) == ["encx.w"]  # prefixes match whole names


def test_export_weights(tmp_path):
    net = _net()
    out = ckpt.export_weights(net, _RunConfig(width=8), tmp_path / "ship" / "stage2.safetensors")
    assert out.is_file() and ckpt.exported_config_path(out).name == "stage2.yaml"
    assert load_config(_RunConfig, ckpt.exported_config_path(out)) == _RunConfig(width=8)
    other = _net(seed=4)
    ckpt.load_model_weights(out, other)
    assert torch.equal(other[2].weight, net[2].weight)
    with pytest.raises(DisposeInputError, match="safetensors"):
        ckpt.export_weights(net, _RunConfig(), tmp_path / "x.pt")


def test_corrupt_files_raise_input_errors(tmp_path):
    net = _net()
    path = ckpt.save_checkpoint(tmp_path, 5, net)
    (path / "state.json").write_text("{not json")
    with pytest.raises(DisposeInputError, match="state.json"):
        ckpt.load_checkpoint(path)
    (tmp_path / "bad.safetensors").write_bytes(b"garbage")
    with pytest.raises(DisposeInputError, match="bad.safetensors"):
        ckpt.load_model_weights(tmp_path / "bad.safetensors", net)
    with pytest.raises(DisposeInputError, match="not a checkpoint"):
        ckpt.load_checkpoint(tmp_path / "nope")


def test_checkpoints_and_atomic_writes_get_plain_permissions(tmp_path):
    """Not the owner-only modes of the temporary files and folders they are written through."""
    import os
    from dispose.fileio import atomic_write_text
    mask = os.umask(0o022)
    try:
        net, opt, sched = _trained()
        path = ckpt.save_checkpoint(tmp_path, 1, net, opt, sched, _RunConfig())
        atomic_write_text(tmp_path / "x.json", "{}")
        assert path.stat().st_mode & 0o777 == 0o755
        assert {(p.stat().st_mode & 0o777) for p in path.iterdir()} == {0o644}
        assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(mask)
