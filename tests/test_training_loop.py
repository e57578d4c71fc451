"""The training loop: learning, exact resume (SIGINT, Ctrl-C in user code, crash), NaN safety, outputs."""
from __future__ import annotations

import json
import logging
import math
import os
import signal
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from dispose.configio import load_config
from dispose.errors import DisposeInputError
from dispose.training import checkpoint as ckpt
from dispose.training.loop import TrainConfig, TrainingInterrupted, train
from dispose.training.schedule import OptimConfig

W_TRUE = np.array([[0.3], [-0.6], [0.2], [0.9]], dtype=np.float32)


@dataclass(frozen=True)
class _RunConfig:
    hidden: int = 16
    train: TrainConfig = TrainConfig()


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Dropout(0.2), torch.nn.Linear(16, 1))


def _batches(step, rng, shard):
    x = rng.standard_normal((shard.global_batch_size, 4)).astype(np.float32)
    return shard.take((torch.from_numpy(x), torch.from_numpy(x @ W_TRUE)))


def _mse(model, batch):
    x, y = batch
    loss = (model(x) - y).pow(2).mean()
    return loss, {"mse": loss.detach(), "half": 0.5 * float(loss.detach())}


def _cfg(**kw) -> TrainConfig:
    base = dict(max_steps=20, batch_size=4, log_every=2, ckpt_every=5, keep_last=2, device="cpu",
                plot_curves=False, optim=OptimConfig(lr=3e-2, warmup_steps=3, eta_min=1e-4))
    return TrainConfig(**{**base, **kw})


def _run(out, cfg=None, batches=_batches, loss_fn=_mse, **kw):
    net = _net()
    cfg = cfg or _cfg()
    summary = train(net, loss_fn, batches, cfg, out, config_to_save=_RunConfig(train=cfg), progress=False, **kw)
    return net, summary


def _assert_same_weights(a, b):
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert ka == kb and torch.equal(va, vb), ka


def _train_records(out):
    return [r for r in map(json.loads, (out / "log.jsonl").read_text().splitlines()) if r["kind"] == "train"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 20-step run."""
    out = tmp_path_factory.mktemp("ref")
    net, summary = _run(out)
    return out, net, summary


def test_learns_and_writes_outputs(reference):
    out, net, summary = reference
    assert summary.steps == 20 and summary.start_step == 0 and summary.skipped_steps == 0
    recs = _train_records(out)
    assert [r["step"] for r in recs] == list(range(2, 21, 2))
    assert recs[-1]["loss"] < 0.5 * recs[0]["loss"]
    assert recs[-1]["parts"]["half"] == pytest.approx(0.5 * recs[-1]["parts"]["mse"])
    assert summary.final_loss == recs[-1]["loss"] and recs[0]["lr"] < 3e-2 and recs[-1]["lr"] < 3e-2
    assert [p.name for p in ckpt.list_checkpoints(out / "checkpoints")] == ["step_00000015", "step_00000020"]
    assert summary.checkpoint.name == "step_00000020"
    assert load_config(_RunConfig, summary.checkpoint / "config.yaml") == _RunConfig(train=_cfg())


def test_sigint_resume_is_bit_exact(reference, tmp_path):
    _, ref_net, _ = reference
    sent = []

    def interrupting(step, rng, shard):
        if step == 12 and not sent:
            sent.append(step)
            os.kill(os.getpid(), signal.SIGINT)  # deferred by train() to the end of this step
        return _batches(step, rng, shard)

    with pytest.raises(TrainingInterrupted) as err:
        _run(tmp_path, batches=interrupting)
    assert err.value.step == 13 and err.value.checkpoint.name == "step_00000013"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored
    net, summary = _run(tmp_path)
    assert summary.start_step == 13 and summary.steps == 20
    _assert_same_weights(net, ref_net)


def test_keyboard_interrupt_in_user_code_saves_and_resumes(reference, tmp_path):
    _, ref_net, _ = reference

    def raising(step, rng, shard):
        if step == 7:
            raise KeyboardInterrupt
        return _batches(step, rng, shard)

    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, batches=raising)
    assert ckpt.load_latest(tmp_path / "checkpoints").step == 7
    net, _ = _run(tmp_path)
    _assert_same_weights(net, ref_net)


@pytest.mark.parametrize("reseed", [True, False])
def test_crash_resume_from_periodic_checkpoint_is_bit_exact(tmp_path, reseed):
    """Without per-step reseeding, the RNG states restored from the checkpoint keep dropout exact."""
    cfg = _cfg(reseed_each_step=reseed)
    ref_net, _ = _run(tmp_path / "ref", cfg)

    def crashing(step, rng, shard):
        if step == 13:
            raise RuntimeError("simulated crash")
        return _batches(step, rng, shard)

    with pytest.raises(RuntimeError, match="simulated"):
        _run(tmp_path / "run", cfg, batches=crashing)
    net, summary = _run(tmp_path / "run", cfg)
    assert summary.start_step == 10
    _assert_same_weights(net, ref_net)
    assert _train_records(tmp_path / "run") == [
        {**r, "elapsed_s": q["elapsed_s"]} for r, q in zip(_train_records(tmp_path / "ref"),
                                                           _train_records(tmp_path / "run"))]


def test_a_longer_resumed_run_follows_the_new_schedule_from_the_resume_step(tmp_path):
    """Resumed with more steps, the first resumed step already trains at the re-fitted schedule's rate (the
    optimiser state restored the old schedule's rate for it, one step behind the re-fit)."""
    from dispose.training.schedule import lr_factor
    _run(tmp_path, _cfg(max_steps=10, log_every=1, ckpt_every=10))
    longer = _cfg(max_steps=14, log_every=1, ckpt_every=10)
    _run(tmp_path, longer)
    rates = {r["step"]: r["lr"] for r in _train_records(tmp_path)}
    for step in (11, 12, 14):  # a log record's step counts the steps done: record s used the rate of step s - 1
        assert rates[step] == pytest.approx(longer.optim.lr * lr_factor(step - 1, longer.optim, 14), rel=1e-9)
    assert rates[11] != pytest.approx(longer.optim.lr * lr_factor(10, longer.optim, 10))


def test_nonfinite_steps_are_skipped(tmp_path, caplog):
    def sometimes_bad(model, batch):
        loss, parts = _mse(model, batch)
        step = sometimes_bad.calls
        sometimes_bad.calls += 1
        if step == 3:
            return loss * float("nan"), parts
        if step == 5:  # finite loss, non-finite gradient: d sqrt(u)/du at u = 0
            return loss + torch.sqrt(0.0 * loss), parts
        return loss, parts

    sometimes_bad.calls = 0
    with caplog.at_level(logging.WARNING, logger="dispose.training.loop"):
        net, summary = _run(tmp_path, _cfg(max_steps=8, ckpt_every=4), loss_fn=sometimes_bad)
    assert summary.skipped_steps == 2 and summary.steps == 8
    assert sum("update skipped" in r.getMessage() for r in caplog.records) == 2
    assert all(torch.isfinite(p).all() for p in net.parameters())
    state = ckpt.load_latest(tmp_path / "checkpoints")
    assert all(int(s["step"]) == 6 for s in state.optimizer_state["state"].values())  # 8 - 2 Adam updates
    assert state.extra["skipped_steps"] == 2
    assert all(r["loss"] is not None and math.isfinite(r["loss"]) for r in _train_records(tmp_path))


def test_too_many_nonfinite_steps_stop(tmp_path):
    def always_nan(model, batch):
        loss, parts = _mse(model, batch)
        return loss * float("inf"), parts

    with pytest.raises(RuntimeError, match="3 consecutive non-finite"):
        _run(tmp_path, _cfg(max_consecutive_skips=3), loss_fn=always_nan)


def test_fresh_run_refuses_existing_checkpoints(reference):
    out, _, _ = reference
    with pytest.raises(DisposeInputError, match="already holds checkpoints"):
        _run(out, resume=False)


def test_resume_of_finished_run_does_nothing(reference):
    out, ref_net, _ = reference
    net, summary = _run(out)
    assert summary.start_step == summary.steps == 20
    _assert_same_weights(net, ref_net)


def test_iterator_and_two_argument_sources(tmp_path):
    gen = np.random.default_rng(0)
    seen = []

    def it():
        while True:
            x = gen.standard_normal((4, 4)).astype(np.float32)
            yield torch.from_numpy(x), torch.from_numpy(x @ W_TRUE)

    _, summary = _run(tmp_path / "it", _cfg(max_steps=4), batches=it())
    assert summary.steps == 4

    def two(step, rng):
        seen.append(step)
        return _batches(step, rng, type("S", (), {"global_batch_size": 4, "take": staticmethod(lambda b: b)}))

    _run(tmp_path / "two", _cfg(max_steps=3), batches=two)
    assert seen == [0, 1, 2]
    _, summary = _run(tmp_path / "short", _cfg(max_steps=10), batches=iter([next(it()) for _ in range(3)]))
    assert summary.steps == 3 and summary.checkpoint.name == "step_00000003"


def test_evaluate_monitor_and_curves(tmp_path):
    calls = []

    def evaluate(model, step):
        assert not model.training
        calls.append(step)
        return {"score": -float(step == 4)}  # best at step 2 (0), worse at 4 (-1), equal at 6 (0)

    _, summary = _run(tmp_path, _cfg(max_steps=6, eval_every=2, monitor="score", plot_curves=True),
                      evaluate=evaluate)
    assert calls == [2, 4, 6] and summary.best_metric == 0.0
    assert (tmp_path / "best" / "model.safetensors").is_file() and (tmp_path / "best" / "model.yaml").is_file()
    evals = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in evals if r["kind"] == "eval"] == [2, 4, 6]
    assert summary.curves_path.is_file() and summary.curves_path.stat().st_size > 1000
    with pytest.raises(DisposeInputError, match="monitored metric"):
        _run(tmp_path / "bad", _cfg(max_steps=2, eval_every=1, monitor="nope"), evaluate=evaluate)


def test_config_validation():
    with pytest.raises(DisposeInputError, match="max_steps"):
        TrainConfig(max_steps=0)
    with pytest.raises(DisposeInputError, match="monitor_mode"):
        TrainConfig(monitor_mode="up")
    for name in ("seed", "keep_last", "eval_every"):
        with pytest.raises(DisposeInputError, match=f"{name} must be >= 0, got -1") as info:
            TrainConfig(**{name: -1})
        assert info.value.field == f"train.{name}" and info.value.fix == f"e.g. {name}: {getattr(TrainConfig(), name)}"
    assert TrainConfig().seed == 925 and TrainConfig().optim == OptimConfig()


def test_resume_without_any_checkpoint_starts_a_fresh_log(tmp_path):
    """A run stopped before its first checkpoint, resumed: the old records must not stay in the log."""
    _run(tmp_path, cfg=_cfg(max_steps=4, ckpt_every=100), resume=False)
    import shutil
    shutil.rmtree(tmp_path / "checkpoints")  # as if killed before the first save
    _run(tmp_path, cfg=_cfg(max_steps=6, ckpt_every=100), resume=True)
    assert [r["step"] for r in _train_records(tmp_path)] == [2, 4, 6]


def test_one_run_per_folder_and_a_killed_saves_temporaries_go(tmp_path):
    """Two runs on one folder interleaved their checkpoints; a kill -9 inside a save left .tmp-* folders."""
    from dispose.fileio import lock_folder, unlock
    ckpt = tmp_path / "checkpoints"
    (ckpt / ".tmp-step_00000020-ab12cd34").mkdir(parents=True)
    (ckpt / ".tmp-step_00000020-ab12cd34" / "model.safetensors").write_bytes(b"half")
    (ckpt / ".latest.x7yz_123.tmp").write_text("step_")
    (tmp_path / ".tmp-mine").mkdir()  # the run folder's own entries are never touched
    held = lock_folder(tmp_path, "busy", "--out", "wait")  # another run holds the folder
    try:
        with pytest.raises(DisposeInputError, match="another dispose train run") as e:
            _run(tmp_path)
        assert e.value.field == "--out"
    finally:
        unlock(held)
    _run(tmp_path)
    assert not [p.name for p in ckpt.iterdir() if p.name.startswith(".")] and (tmp_path / ".tmp-mine").is_dir()
