"""Single-process or ``torchrun`` data-parallel training helpers.

Under ``torchrun --nproc_per_node K ...`` every process sees the environment
variables ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` (and ``MASTER_ADDR``,
``MASTER_PORT``). :func:`init_distributed` reads them and, when
``WORLD_SIZE > 1``, opens the default process group (``nccl`` on GPUs, ``gloo``
on the CPU); without them it returns a one-process context and nothing else
changes. The model is wrapped in ``DistributedDataParallel`` (gradients are
averaged across ranks), each rank draws its own :class:`Shard` of every global
batch (:func:`batch_source`), and only rank 0 writes files.

>>> ctx = DistContext.single()
>>> ctx.is_main, ctx.world_size
(True, 1)
>>> Shard(rank=1, world_size=2, batch_size=3).global_slice
slice(3, 6, None)
"""
from __future__ import annotations

import dataclasses
import inspect
import os
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from dispose.checks import check_choice
from dispose.errors import DisposeInputError
from dispose.nested import map_tensors
from dispose.training.seeding import step_rng

ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
DEVICE_CHOICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in a (possibly one-process) data-parallel job.

    Attributes:
        rank: global rank in 0..world_size-1.
        world_size: number of processes.
        local_rank: rank on this machine (picks the GPU).
        device: the device this rank computes on.
        owns_group: True when :func:`init_distributed` opened the process group
            (so :func:`shutdown_distributed` closes it).
    """

    rank: int
    world_size: int
    local_rank: int
    device: torch.device
    owns_group: bool = False

    @staticmethod
    def single(device: str | torch.device = "cpu") -> "DistContext":
        """A one-process context on ``device``."""
        return DistContext(0, 1, 0, torch.device(device))

    @property
    def is_main(self) -> bool:
        """Rank 0: the only rank that writes checkpoints, logs and plots."""
        return self.rank == 0

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1


@dataclass(frozen=True)
class Shard:
    """The part of a global batch that one rank trains on.

    The global batch has ``world_size * batch_size`` samples; rank ``r`` owns
    samples ``[r * batch_size, (r + 1) * batch_size)``. With a mean-reduced loss
    the averaged DDP gradient equals the one of a single process on the whole
    global batch.
    """

    rank: int
    world_size: int
    batch_size: int  # per rank

    @property
    def global_batch_size(self) -> int:
        return self.batch_size * self.world_size

    @property
    def global_slice(self) -> slice:
        return slice(self.rank * self.batch_size, (self.rank + 1) * self.batch_size)

    def take(self, batch: Any) -> Any:
        """This rank's rows (dim 0) of a global batch: tensors / arrays inside tuples, lists, dicts, dataclasses."""
        if isinstance(batch, torch.Tensor) or hasattr(batch, "__array__") and hasattr(batch, "shape"):
            if batch.shape[0] != self.global_batch_size:
                raise DisposeInputError(
                    f"a global batch must have {self.global_batch_size} rows (world {self.world_size} x "
                    f"batch {self.batch_size}), got {batch.shape[0]}", field="batch",
                    fix="draw shard.global_batch_size samples before shard.take(...)")
            return batch[self.global_slice]
        if isinstance(batch, tuple) and hasattr(batch, "_fields"):
            return type(batch)(*(self.take(x) for x in batch))
        if isinstance(batch, (tuple, list)):
            return type(batch)(self.take(x) for x in batch)
        if isinstance(batch, dict):
            return {k: self.take(v) for k, v in batch.items()}
        if dataclasses.is_dataclass(batch) and not isinstance(batch, type):
            return dataclasses.replace(batch, **{f.name: self.take(getattr(batch, f.name))
                                                 for f in dataclasses.fields(batch) if f.init})
        return batch


RANK_SEED_RANGE = 2**62  # ours: the shared draw that seeds each rank's generator


def rank_rng(rng: np.random.Generator, shard: Shard | None) -> np.random.Generator:
    """``rng`` itself in one process; under several ranks a generator of this rank's own, seeded from
    one draw of the shared ``rng`` (so ranks draw different samples, reproducibly)."""
    if shard is None or shard.world_size == 1:
        return rng
    return np.random.default_rng([int(rng.integers(0, RANK_SEED_RANGE)), shard.rank])


def is_main_process() -> bool:
    """Rank 0 of a torchrun job (``RANK`` unset: a single process), also outside :func:`train`."""
    return os.environ.get("RANK", "0") == "0"


def _takes_shard(fn: Callable) -> bool:
    try:
        inspect.signature(fn).bind(0, None, None)
        return True
    except TypeError:
        return False
    except ValueError:  # builtins without a signature
        return False


def batch_source(batches: Iterable | Callable, seed: int, shard: Shard) -> Callable[[int], Any]:
    """``get(step) -> batch`` for an iterator or a ``(step, rng[, shard])`` callable."""
    if callable(batches) and not hasattr(batches, "__next__"):
        with_shard = _takes_shard(batches)
        if shard.world_size > 1 and not with_shard:
            raise DisposeInputError(
                "under torchrun the batch callable must take (step, rng, shard)", field="batches",
                fix="add a shard argument and return shard.take(global_batch)")
        if with_shard:
            return lambda step: batches(step, step_rng(seed, step), shard)
        return lambda step: batches(step, step_rng(seed, step))
    it = iter(batches)
    return lambda step: next(it)


def move_to(batch: Any, device: torch.device) -> Any:
    """Move tensors (inside tuples, lists, dicts, dataclasses, or objects with ``.to``) to ``device``."""
    return map_tensors(batch, lambda t: t.to(device, non_blocking=True), lambda o: o.to(device))


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise DisposeInputError(f"environment variable {name}={raw!r} is not an integer", field=name,
                                fix="launch with torchrun, which sets RANK, WORLD_SIZE and LOCAL_RANK") from None


def pick_device(choice: str, local_rank: int = 0) -> torch.device:
    """``"auto"``: ``cuda:<local_rank>`` when a GPU is present, else the CPU; or ``"cpu"`` / ``"cuda"``."""
    check_choice(choice, DEVICE_CHOICES, "device")
    if choice == "cuda" and not torch.cuda.is_available():
        raise DisposeInputError("device 'cuda' asked for but no GPU is visible", field="device",
                                fix="use device 'auto' or 'cpu'")
    if choice == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    return torch.device("cuda", local_rank % torch.cuda.device_count())


def init_distributed(device: str = "auto") -> DistContext:
    """Read the torchrun environment; open the process group when ``WORLD_SIZE > 1``.

    An already open default group (opened by the caller) is reused.
    """
    world = _env_int("WORLD_SIZE", 1)
    rank = _env_int("RANK", 0)
    local_rank = _env_int("LOCAL_RANK", rank)
    if world < 1 or not 0 <= rank < world:
        raise DisposeInputError(f"RANK={rank} does not fit WORLD_SIZE={world}", field="RANK",
                                fix="launch with torchrun, which sets both")
    dev = pick_device(device, local_rank)
    if world == 1:
        return DistContext(0, 1, 0, dev)
    owns = False
    if not dist.is_initialized():
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo", init_method="env://",
                                rank=rank, world_size=world)
        owns = True
    return DistContext(rank, world, local_rank, dev, owns)


def shutdown_distributed(ctx: DistContext) -> None:
    """Close the process group if :func:`init_distributed` opened it."""
    if ctx.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, ctx: DistContext, find_unused_parameters: bool = False,
               sync_batchnorm: bool = False) -> torch.nn.Module:
    """``model`` itself for one process, else a DDP wrapper (optionally with SyncBatchNorm).

    The model must already be on ``ctx.device``. DDP broadcasts rank 0's
    parameters and buffers to every rank here.
    """
    if not ctx.is_distributed:
        return model
    if sync_batchnorm:
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=find_unused_parameters)


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The bare module inside DDP / ``torch.compile`` wrappers."""
    if isinstance(model, DistributedDataParallel):
        model = model.module
    return getattr(model, "_orig_mod", model)


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (no-op for one process)."""
    if ctx.is_distributed:
        if ctx.device.type == "cuda":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()


def all_reduce_max(values: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Element-wise max of a small float tensor over ranks (on a copy)."""
    out = values.to(ctx.device, torch.float32).clone()
    if ctx.is_distributed:
        dist.all_reduce(out, op=dist.ReduceOp.MAX)
    return out.cpu()


def gather_objects(obj: Any, ctx: DistContext) -> list:
    """Every rank's picklable ``obj``, in rank order (``[obj]`` for one process)."""
    if not ctx.is_distributed:
        return [obj]
    out: list = [None] * ctx.world_size
    dist.all_gather_object(out, obj)
    return out
