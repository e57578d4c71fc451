"""Data-parallel inference over frames: ``workers`` processes, each running the method on 1 thread.

Frames are independent, and the per-frame tensors of the keypoint pipeline hold a few
hundred numbers, so a second torch intra-op thread on a 2-core machine mostly waits at
barriers (docs/benchmarks.md). Two processes of one thread each use both cores fully.

:class:`ParallelRunner` starts a ``spawn`` process pool whose workers each build the
method once (:class:`MethodSpec`, by name, like ``dispose predict``) and run one warm-up
frame; :meth:`ParallelRunner.predict` then sends contiguous chunks of frames
(``predict_batch`` inside each worker when the method has it) and returns the predictions
in frame order. The results equal a single-process run (each frame is computed the same
way; Stage I batches are independent per frame).
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import pickle
import signal
import threading
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Sequence

from tqdm import tqdm

from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.pipeline.methods import Method, PipelineConfig, check_method_checkpoints, make_method
from dispose.pipeline.output import FramePrediction

# ours: frames per Stage I / Stage II batch (the batched benchmarks' size; docs/benchmarks.md)
DEFAULT_BATCH_FRAMES = 32
# receives the predictions of each finished chunk of frames, in frame order
ChunkSink = Callable[[list[FramePrediction]], None]
# ours: how often a worker checks that the parent process is still alive (seconds)
PARENT_POLL_SECONDS = 1.0
# ours: how long a start-up probe task holds its worker, so that the probes spread over all workers
PROBE_SECONDS = 0.05


@dataclass(frozen=True)
class MethodSpec:
    """How a worker builds its method: ``make_method(name, cfg, checkpoint, stage2_checkpoint)``."""

    name: str
    cfg: PipelineConfig = field(default_factory=PipelineConfig)
    checkpoint: str | None = None
    stage2_checkpoint: str | None = None

    def build(self) -> Method:
        return make_method(self.name, self.cfg, self.checkpoint, self.stage2_checkpoint)

    def check(self) -> "MethodSpec":
        """The method's checkpoint checks (:func:`~dispose.pipeline.methods.check_method_checkpoints`),
        before any data is read; returns the spec."""
        check_method_checkpoints(self.name, self.checkpoint, self.stage2_checkpoint)
        return self


def predict_frames(method: Method, frames: Sequence[Frame], batch_frames: int = DEFAULT_BATCH_FRAMES
                   ) -> list[FramePrediction]:
    """Predictions of ``frames`` in order: ``predict_batch`` on chunks when the method has it, else frame by frame."""
    batched = getattr(method, "predict_batch", None)
    if batched is None or batch_frames <= 1:
        return [method(f) for f in frames]
    out: list[FramePrediction] = []
    for s in range(0, len(frames), batch_frames):
        out += batched(list(frames[s: s + batch_frames]))
    return out


_WORKER: dict = {}


def _exit_when_orphaned(parent: int) -> None:
    """A worker's watchdog: exit once the parent process is gone (``kill -9`` of the command leaves the
    pool's workers running otherwise, holding memory and the caller's output pipes)."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_SECONDS)
    os._exit(1)


# A warning raised in a worker, sent to the parent: (text, category, file name, line number).
WorkerWarning = tuple[str, type, str, int]


def _picklable(category: type) -> type:
    """``category``, or UserWarning for a class the parent could not unpickle (defined in a function)."""
    try:
        pickle.dumps(category)
    except (pickle.PicklingError, AttributeError, TypeError):
        return UserWarning
    return category


def _recorded(caught: Sequence[warnings.WarningMessage]) -> list[WorkerWarning]:
    return [(str(w.message), _picklable(w.category), w.filename, w.lineno) for w in caught]


def _init_worker(spec: MethodSpec, warmup: Frame | None, batch_frames: int) -> None:
    import torch
    threading.Thread(target=_exit_when_orphaned, args=(os.getppid(),), daemon=True).start()
    torch.set_num_threads(1)
    _WORKER["batch_frames"] = batch_frames
    with warnings.catch_warnings(record=True) as caught:  # the parent shows them (_worker_probe)
        warnings.simplefilter("always")
        try:
            _WORKER["method"] = spec.build()
        except DisposeInputError as e:  # reported by the start-up probe, so the parent raises it by name
            _WORKER["error"] = str(e)
        else:
            if warmup is not None:
                predict_frames(_WORKER["method"], [warmup], batch_frames)
    _WORKER["startup_warnings"] = _recorded(caught)


def _predict_chunk(frames: Sequence[Frame]) -> tuple[list[FramePrediction], list[WorkerWarning]]:
    """The chunk's predictions and the warnings raised meanwhile (the parent shows them)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        preds = predict_frames(_WORKER["method"], frames, _WORKER["batch_frames"])
    return preds, _recorded(caught)


class _QuietSpawnProcess(mp.get_context("spawn").Process):
    """A "spawn" process started while SIGINT is ignored: the ignored disposition survives the exec, and
    Python keeps it, so a Ctrl-C at the terminal (sent to the whole process group) reaches only the
    parent, which stops the workers itself (no worker tracebacks, e.g. from inside ``import torch``)."""

    def start(self) -> None:
        main = threading.current_thread() is threading.main_thread()  # signal() works there only
        before = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            super().start()
        finally:
            if main:
                signal.signal(signal.SIGINT, before)


class _WorkersContext(type(mp.get_context("spawn"))):
    """The "spawn" context with :class:`_QuietSpawnProcess` workers, each kept in ``started``."""

    def __init__(self) -> None:
        super().__init__()
        self.started: list[_QuietSpawnProcess] = []

    def Process(self, *args, **kwargs) -> _QuietSpawnProcess:  # noqa: N802 (the context API's name)
        process = _QuietSpawnProcess(*args, **kwargs)
        self.started.append(process)
        return process


class ParallelRunner:
    """A pool of ``workers`` processes running one method; use as a context manager.

    Args:
        spec: the method to build in every worker.
        workers: processes (>= 1).
        batch_frames: frames per batched call inside a worker.
        warmup: a frame every worker predicts once at start-up (imports, allocator), or None.
    Attributes:
        startup_seconds: wall-clock of starting the pool and building + warming every worker.
    """

    def __init__(self, spec: MethodSpec, workers: int, batch_frames: int = DEFAULT_BATCH_FRAMES,
                 warmup: Frame | None = None):
        if workers < 1:
            raise DisposeInputError(f"workers must be >= 1, got {workers}", field="--workers", fix="use 1 or 2")
        self.spec, self.workers, self.batch_frames = spec, int(workers), max(int(batch_frames), 1)
        self._shown: set[tuple[str, type]] = set()
        t0 = time.perf_counter()
        context = _WorkersContext()
        self._processes = context.started  # the workers started
        self._pool = ProcessPoolExecutor(self.workers, mp_context=context,
                                         initializer=_init_worker, initargs=(spec, warmup, self.batch_frames))
        # start and warm every worker now (the pool starts them lazily), so start-up is not timed as work
        seen: set[int] = set()
        try:
            while len(seen) < self.workers:
                for pid, error, raised in self._pool.map(_worker_probe, range(self.workers)):
                    self._show(raised)
                    if error is not None:  # the method could not be built (bad name, checkpoint, ...)
                        self._pool.shutdown(cancel_futures=True)
                        raise DisposeInputError(error)
                    seen.add(pid)
        except BrokenProcessPool as e:
            self._pool.shutdown(cancel_futures=True)
            raise DisposeInputError(f"a worker process failed to start ({e})", field="--workers",
                                    fix="see the worker's traceback above; run with --workers 1 to debug") from None
        except BaseException:  # Ctrl-C or SIGTERM during start-up: stop the workers now
            self._stop()
            raise
        self.startup_seconds = time.perf_counter() - t0

    def _show(self, raised: Sequence[WorkerWarning]) -> None:
        """Raise the workers' warnings in this process, each text once per runner (every worker
        raises the same ones), attributed to where the worker raised them."""
        for text, category, filename, lineno in raised:
            if (text, category) not in self._shown:
                self._shown.add((text, category))
                warnings.warn_explicit(text, category, filename, lineno)

    def predict(self, frames: Sequence[Frame], progress: bool = False, desc: str = "frames",
                on_chunk: ChunkSink | None = None) -> list[FramePrediction]:
        """Predictions of ``frames``, in order; equal contiguous chunks of at most ``batch_frames`` per
        task; ``on_chunk`` receives each chunk's predictions in frame order as they arrive."""
        frames = list(frames)
        if not frames:
            return []
        # equal chunks of at most batch_frames, a multiple of the worker count, so no worker idles at the end
        count = self.workers * math.ceil(len(frames) / (self.workers * self.batch_frames))
        size = math.ceil(len(frames) / count)
        chunks = [frames[s: s + size] for s in range(0, len(frames), size)]
        out: list[FramePrediction] = []
        with tqdm(total=len(frames), desc=desc, disable=not progress, unit="frame") as bar:
            for preds, raised in self._pool.map(_predict_chunk, chunks):
                self._show(raised)
                if on_chunk is not None:
                    on_chunk(preds)
                out += preds
                bar.update(len(preds))
        return out

    def close(self) -> None:
        """Shut the pool down after the running chunks (none are running after :meth:`predict`)."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def _stop(self) -> None:
        """Stop at once: terminate the workers (their running chunks are lost, the finished ones were
        handed on), so that an interrupted run saves its frames without waiting for them."""
        for process in self._processes:
            if process.is_alive():
                process.terminate()
        # quick once they are gone; the pool reaps them itself (a join of ours would race its waitpid)
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ParallelRunner":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and issubclass(exc_type, (KeyboardInterrupt, SystemExit)):
            self._stop()
        else:
            self.close()


def _worker_probe(_: int) -> tuple[int, str | None, list[WorkerWarning]]:
    """(pid, the worker's start-up error or None, its start-up warnings: each probe of a worker
    takes them, so they are shown once)."""
    time.sleep(PROBE_SECONDS)
    return os.getpid(), _WORKER.get("error"), _WORKER.pop("startup_warnings", [])
