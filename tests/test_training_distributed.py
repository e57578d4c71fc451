"""Data parallelism: 2 gloo CPU ranks with batch b == 1 process with batch 2b; shards; env parsing."""
from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from dispose.errors import DisposeInputError
from dispose.training import checkpoint as ckpt
from dispose.training.distributed import (DistContext, Shard, batch_source, init_distributed, move_to,
                                          unwrap_model, wrap_model)
from dispose.training.loop import TrainConfig, train
from dispose.training.schedule import OptimConfig

B, STEPS, NAN_STEP = 3, 6, 2
W_TRUE = np.array([[0.3], [-0.6], [0.2], [0.9]], dtype=np.float32)


def _net() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))


def _batches(step, rng, shard):
    x = rng.standard_normal((shard.global_batch_size, 4)).astype(np.float32)
    return shard.take((torch.from_numpy(x), torch.from_numpy(x @ W_TRUE)))


def _loss_fn(nan_on_rank: int | None):
    """Mean squared error; NaN at step NAN_STEP on rank ``nan_on_rank`` (the other ranks stay finite)."""
    calls = [0]

    def loss_fn(model, batch):
        x, y = batch
        loss = (model(x) - y).pow(2).mean()
        rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else 0
        if calls[0] == NAN_STEP and rank == nan_on_rank:
            loss = loss * float("nan")
        calls[0] += 1
        return loss, {"mse": loss.detach()}

    return loss_fn


def _cfg(batch_size: int) -> TrainConfig:
    return TrainConfig(max_steps=STEPS, batch_size=batch_size, log_every=2, ckpt_every=3, device="cpu",
                       plot_curves=False, find_unused_parameters=False,
                       optim=OptimConfig(lr=3e-2, warmup_steps=2, eta_min=1e-4))


def _worker(rank: int, port: int, out: str) -> None:
    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE="2", LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    ctx = init_distributed("cpu")  # opens the gloo group; train() below reuses it
    assert ctx.world_size == 2 and ctx.owns_group
    train(_net(), _loss_fn(None), _batches, _cfg(B), os.path.join(out, "plain"), progress=False, dist_ctx=ctx)
    train(_net(), _loss_fn(1), _batches, _cfg(B), os.path.join(out, "nan"), progress=False, dist_ctx=ctx)
    torch.distributed.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    # fork: the children share the already imported torch, so start-up takes well under a second
    procs = mp.start_processes(_worker, args=(_free_port(), str(out)), nprocs=2, join=False, start_method="fork")
    deadline = time.time() + 120
    while not procs.join(timeout=1):
        if time.time() > deadline:
            for p in procs.processes:
                p.kill()
            pytest.fail("DDP workers timed out")
    return out


@pytest.mark.parametrize("scenario, nan_on_rank", [("plain", None), ("nan", 1)])
def test_two_ranks_match_one_process_with_double_batch(two_ranks, tmp_path, scenario, nan_on_rank):
    single = _net()
    summary = train(single, _loss_fn(0 if nan_on_rank is not None else None), _batches, _cfg(2 * B),
                    tmp_path, progress=False, dist_ctx=DistContext.single())
    ddp = _net()
    ckpt.load_model_weights(two_ranks / scenario / "checkpoints", ddp)
    moved = max(float((a - b).detach().abs().max()) for a, b in zip(single.parameters(), _net().parameters()))
    assert moved > 1e-2  # the test is not vacuous: training changed the weights
    for a, b in zip(single.parameters(), ddp.parameters()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    state = ckpt.load_latest(two_ranks / scenario / "checkpoints")
    assert state.extra["skipped_steps"] == summary.skipped_steps == (1 if nan_on_rank is not None else 0)
    # rank 0 alone wrote the log, with losses averaged over both ranks
    ddp_log = (two_ranks / scenario / "log.jsonl").read_text().splitlines()
    one_log = (tmp_path / "log.jsonl").read_text().splitlines()
    assert len(ddp_log) == len(one_log) == STEPS // 2
    for a, b in zip(map(json.loads, ddp_log), map(json.loads, one_log)):
        assert a["step"] == b["step"] and a["loss"] == pytest.approx(b["loss"], rel=1e-5)


def test_shard_take():
    x = torch.arange(12).reshape(6, 2)

    @dataclass(frozen=True)
    class Batch:
        x: torch.Tensor
        names: tuple

    shard = Shard(rank=1, world_size=3, batch_size=2)
    assert shard.global_batch_size == 6
    assert torch.equal(shard.take(x), x[2:4])
    got = shard.take({"a": (x, np.arange(6)), "b": Batch(x, ("n",))})
    assert torch.equal(got["a"][0], x[2:4]) and got["a"][1].tolist() == [2, 3] and got["b"].names == ("n",)
    with pytest.raises(DisposeInputError, match="6 rows"):
        shard.take(torch.zeros(4))


def test_batch_source_forms():
    shard = Shard(0, 1, 2)
    three = batch_source(lambda step, rng, s: (step, s.batch_size, int(rng.integers(1 << 30))), 7, shard)
    two = batch_source(lambda step, rng: (step, int(rng.integers(1 << 30))), 7, shard)
    assert three(4)[:2] == (4, 2) and three(4)[2] == two(4)[1]  # same data rng for a step
    assert two(4) != two(5)
    it = batch_source(iter([1, 2]), 7, shard)
    assert (it(0), it(1)) == (1, 2)
    with pytest.raises(DisposeInputError, match="shard"):
        batch_source(lambda step, rng: None, 7, Shard(0, 2, 2))


def test_init_distributed_single_and_bad_env(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    ctx = init_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.is_main, ctx.device.type) == (0, 1, True, "cpu")
    net = torch.nn.Linear(2, 2)
    assert wrap_model(net, ctx) is net and unwrap_model(net) is net
    monkeypatch.setenv("WORLD_SIZE", "two")
    with pytest.raises(DisposeInputError, match="WORLD_SIZE"):
        init_distributed("cpu")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(DisposeInputError, match="RANK=2"):
        init_distributed("cpu")
    monkeypatch.delenv("WORLD_SIZE")
    monkeypatch.delenv("RANK")
    with pytest.raises(DisposeInputError, match="device"):
        init_distributed("tpu")


def test_move_to():
    @dataclass(frozen=True)
    class Batch:
        x: torch.Tensor
        k: int

    got = move_to({"a": [torch.zeros(1)], "b": Batch(torch.ones(1, dtype=torch.float64), 3)}, torch.device("cpu"))
    assert got["b"].k == 3 and got["b"].x.dtype == torch.float64 and got["a"][0].device.type == "cpu"
