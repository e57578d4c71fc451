"""Prediction runs that survive an interruption: finished frames are saved in parts as they come.

While ``dispose predict --out poses.json`` runs, it keeps a folder ``poses.json.partial/``
beside the output::

    run.json                      {"format": "dispose.predict-run", "version": 1, "method": "...",
                                   "settings": {...}}
    part_000000.json, ...         {"frames": [frame entries of the predictions format]}
    lock                          held (``fcntl.flock``; ``msvcrt.locking`` on Windows) by the run writing the folder

A part is written (atomically) once :data:`PART_FRAMES` frames have gathered or
:data:`PART_SECONDS` seconds have passed since the last part, and when the run is stopped
(Ctrl-C, SIGTERM). Running the same command again reads the parts, predicts only the frames
they lack, writes the output file (atomically) from all parts in frame order and removes its
files. ``run.json`` holds everything that changes the predictions (method, checkpoints, flags,
the sizes and modification times of the input files, the code): a resume with other settings
is refused, naming the setting. A second run on the same output while one is running is refused
(the lock). ``kill -9`` loses at most the frames since the last part. When a part cannot be
written (disk full, read-only folder), the run warns once and keeps its frames in memory, so
the output is still written at the end.
"""
from __future__ import annotations

import json
import re
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from dispose.configio import changed_keys
from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.fileio import (LOCK_FILE, atomic_write_text, changed_files, lock_folder, read_json,
                            remove_stale_temporaries, unlock, unlock_and_remove)
from dispose.pipeline.output import (FramePrediction, entry_with_tracks, frame_entry, frames_from_entries,
                                     write_prediction_entries)
from dispose.solvers.pseudo_label_format import MAX_LISTED, NOT_RECORDED, short_repr

RUN_FORMAT = "dispose.predict-run"
RUN_VERSION = 1
RUN_FILE = "run.json"
PART_PATTERN = re.compile(r"part_(\d{6})\.json")
PART_FRAMES = 1000  # ours: frames per part at most (about 0.3-1 MB of JSON at 4 people)
PART_SECONDS = 30.0  # ours: while frames come in, a part is saved at least this often (so Ctrl-C loses none)
PARTIAL_SUFFIX = ".partial"
RESUME_FIX = "run with the same settings, write to another --out, or pass --no-resume to start over"


def partial_folder(out: str | Path) -> Path:
    """The folder where a run writing ``out`` keeps its finished frames: ``out`` + ``.partial``."""
    out = Path(out)
    return out.with_name(out.name + PARTIAL_SUFFIX)


class PredictionInterrupted(KeyboardInterrupt):
    """A resumable run was stopped; ``saved`` of ``total`` frames are kept in ``folder``; ``unsaved``
    finished frames could not be written there (see :meth:`ResumableRun.flush`)."""

    def __init__(self, saved: int, total: int, folder: Path, unsaved: int = 0):
        if saved:
            text = (f"{saved} of {total} frames are saved in {folder}; run the same command again to continue "
                    "(--no-resume starts over)")
        else:
            text = "nothing was saved" if unsaved else "before any frame was finished; nothing was saved"
        if unsaved:
            text += f"; {unsaved} finished frames could not be saved (see the warning above)"
        super().__init__(text)
        self.saved, self.total, self.folder, self.unsaved = saved, total, folder, unsaved


def _shown(value) -> str:
    """A setting's value in a message (``None``: the flag was not given)."""
    return "not set" if value is None or value == NOT_RECORDED else short_repr(value)


CODE_SETTINGS = ("dispose", "code")  # settings that name the dispose version / code (no flag changes them)


START_OVER = "pass --no-resume to start over (or delete the folder)"
# a damaged part: only its frames are lost when it alone goes
DROP_PART = "delete this part file (the frames of the other parts are kept and its own are predicted again), or " + \
    START_OVER
PREDICT_AGAIN = "pass --no-resume to predict every frame again, or write to another --out"


def _read_json(path: Path, what: str, fix: str = START_OVER) -> dict:
    try:
        doc = read_json(path, fix)
    except OSError as e:
        raise DisposeInputError(f"cannot read this {what}: {e.strerror or e}", file=path, fix=fix) from None
    except DisposeInputError as e:
        raise DisposeInputError(f"cannot read this {what}: {e.message}", file=path, field=e.field, fix=fix) from None
    if not isinstance(doc, dict):
        raise DisposeInputError(f"this {what} is not a JSON object", file=path, fix=fix)
    return doc


@dataclass
class ResumableRun:
    """The saved parts of one prediction run (see the module doc).

    Attributes:
        folder: the ``.partial`` folder.
        method: the method's name (stored in the output file).
        settings: JSON-able settings of the run; a resume must have the same.
        flags: the command-line flag of each top-level setting (for error messages).
        done: frame index -> frame entry of every frame saved by earlier runs.
    """

    folder: Path
    method: str
    settings: dict
    flags: dict[str, str] = field(default_factory=dict)
    done: dict[int, dict] = field(default_factory=dict)
    parts: int = 0
    _read: dict[int, FramePrediction] = field(default_factory=dict)  # ``done``'s earlier frames, read back
    _buffer: list[dict] = field(default_factory=list)
    _last_save: float = field(default_factory=time.monotonic)
    _lock: int | None = None  # the held lock file's descriptor
    _saving: bool = True  # False once a part could not be written (frames stay in memory)

    @classmethod
    def open(cls, out: str | Path, method: str, settings: dict, resume: bool = True,
             flags: dict[str, str] | None = None) -> "ResumableRun":
        """The run writing ``out``: the frames saved by an earlier run with the same ``settings``
        (``resume``), else a fresh start (an earlier run's parts are deleted). Takes the folder's
        lock (release it with :meth:`close`, or use the run as a context manager). ``flags``: the
        command-line flag of each top-level setting, named by the error when a resume differs. A
        setting may hold file stats (lists of ``[name, bytes, mtime_ns]``,
        :func:`dispose.fileio.file_stats`): the error then names the files that changed."""
        folder = partial_folder(out)
        settings = json.loads(json.dumps(settings))  # the form it is stored in
        if folder.exists() and not (folder / RUN_FILE).is_file() and not (folder / LOCK_FILE).is_file():
            raise DisposeInputError("exists and is not the folder of an interrupted dispose predict run", file=folder,
                                    field="--out", fix="move it away, or write to another --out")
        folder.mkdir(parents=True, exist_ok=True)
        run = cls(folder, method, settings, flags={"method": "--method", **(flags or {})})
        run._take_lock()
        try:
            # what a run killed mid-write left: its own temporary files, in the folder and beside ``out``
            remove_stale_temporaries(folder, rf"{PART_PATTERN.pattern}|{re.escape(RUN_FILE)}")
            remove_stale_temporaries(Path(out).parent, re.escape(Path(out).name))
            if not resume:
                run._remove_own_files(keep_lock=True)
            if (folder / RUN_FILE).is_file():
                run._load()
            else:
                run._write_run_file()
        except BaseException:
            run.close()
            raise
        return run

    def _write_run_file(self) -> None:
        atomic_write_text(self.folder / RUN_FILE, json.dumps(
            {"format": RUN_FORMAT, "version": RUN_VERSION, "method": self.method, "settings": self.settings}, indent=1))

    def _take_lock(self) -> None:
        self._lock = lock_folder(self.folder, "another dispose predict is writing this output now", "--out",
                                 "wait until it has finished, or write to another --out")

    def close(self) -> None:
        """Release the folder's lock (the saved parts stay)."""
        unlock(self._lock)
        self._lock = None

    def __enter__(self) -> "ResumableRun":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:  # failed or stopped: keep what was saved, or leave nothing behind
            self.abandon()
        self.close()

    def _own_files(self) -> list[Path]:
        return [p for p in self.folder.iterdir() if p.name == RUN_FILE or PART_PATTERN.fullmatch(p.name)]

    def _remove_own_files(self, keep_lock: bool = False) -> list[str]:
        """Delete this format's files (parts, run.json, and the lock unless ``keep_lock``), and the folder
        when nothing else is in it. A user's own files there are left alone, and so is the lock file
        then (it marks the folder as a run's, so that a later run may use it); returns their names."""
        for f in self._own_files():
            f.unlink(missing_ok=True)
        self.done, self.parts, self._read = {}, 0, {}
        others = sorted(p.name for p in self.folder.iterdir() if p.name != LOCK_FILE)
        if keep_lock or others:
            return others
        unlock_and_remove(self.folder, self._lock)
        self._lock = None
        try:
            self.folder.rmdir()
        except OSError:  # appeared meanwhile, or already gone
            pass
        return others

    def _load(self) -> None:
        doc = _read_json(self.folder / RUN_FILE, "run description")
        if doc.get("format") != RUN_FORMAT or doc.get("version") != RUN_VERSION:
            raise DisposeInputError(f"not a version-{RUN_VERSION} {RUN_FORMAT} file", file=self.folder / RUN_FILE,
                                    field="format", fix=START_OVER)
        if not isinstance(doc.get("settings"), dict) or not isinstance(doc.get("method"), str):
            raise DisposeInputError("the run description has no settings or method", file=self.folder / RUN_FILE,
                                    field="settings", fix=START_OVER)
        names = sorted(p.name for p in self.folder.iterdir() if PART_PATTERN.fullmatch(p.name))
        stored = {"method": doc["method"], **doc["settings"]}
        current = {"method": self.method, **self.settings}
        diffs = changed_keys(stored, current, missing=NOT_RECORDED)
        if diffs and not names:  # an earlier run that saved no frame (it failed or was killed early): start over
            self._write_run_file()
            return
        if diffs:
            key, was, now = diffs[0]
            top = key.split(".")[0]
            flag = self.flags.get(top, "--out")
            changed = changed_files(stored.get(top), current.get(top))
            if changed:
                listed = ", ".join(changed[:MAX_LISTED]) + (f" and {len(changed) - MAX_LISTED} more"
                                                           if len(changed) > MAX_LISTED else "")
                raise DisposeInputError("the input files differ from those the saved frames were predicted from: "
                                        f"{listed} (size or modification time)", file=self.folder, field=flag,
                                        fix=PREDICT_AGAIN)
            if top in CODE_SETTINGS:
                raise DisposeInputError("the saved frames were predicted by another version of dispose (its code or "
                                        "shipped checkpoints differ)", file=self.folder, field="--out",
                                        fix=PREDICT_AGAIN)
            raise DisposeInputError(f"the saved frames were predicted with other settings: {key} {_shown(was)} "
                                    f"there, {_shown(now)} now", file=self.folder / RUN_FILE, field=flag,
                                    fix=RESUME_FIX)
        for name in names:
            path = self.folder / name
            entries = _read_json(path, "saved part", DROP_PART).get("frames")
            try:
                for e, pred in zip(entries, frames_from_entries(entries, path)):  # validates every entry
                    self.done[int(e["frame"])] = e
                    self._read[pred.frame] = pred
            except DisposeInputError as e:
                where = f" ({e.field})" if e.field else ""
                raise DisposeInputError(f"this saved part is damaged{where}: {e.message}", file=path,
                                        fix=DROP_PART) from None
        self.parts = 1 + max((int(PART_PATTERN.fullmatch(n).group(1)) for n in names), default=-1)

    def todo(self, frames: Sequence[Frame]) -> list[Frame]:
        """The frames no earlier run saved."""
        return [f for f in frames if f.index not in self.done]

    @property
    def saved(self) -> int:
        """Frames saved so far (earlier runs and this one)."""
        return len(self.done)

    @property
    def unsaved(self) -> int:
        """Finished frames taken but not saved (only after a part could not be written)."""
        return 0 if self._saving else len(self._buffer)

    def add(self, preds: Sequence[FramePrediction]) -> None:
        """Take finished predictions; saves a part when :data:`PART_FRAMES` frames have gathered or
        :data:`PART_SECONDS` seconds passed since the last part."""
        self._buffer += [frame_entry(p) for p in preds]
        if len(self._buffer) >= PART_FRAMES or time.monotonic() - self._last_save >= PART_SECONDS:
            self.flush()

    def flush(self) -> None:
        """Save the frames taken since the last part (nothing when there are none). When the part
        cannot be written, warn once and keep the frames in memory (:meth:`finish` still writes them)."""
        self._last_save = time.monotonic()
        if not self._buffer or not self._saving:
            return
        try:
            atomic_write_text(self.folder / f"part_{self.parts:06d}.json", json.dumps({"frames": self._buffer}))
        except OSError as e:
            self._saving = False
            warnings.warn(f"cannot save finished frames to {self.folder} ({e.strerror or e}): the run goes on "
                          "with them in memory only, so an interruption would lose them", stacklevel=2)
            return
        self.parts += 1
        for e in self._buffer:
            self.done[int(e["frame"])] = e
        self._buffer = []

    def saved_predictions(self, frames: Sequence[Frame], exclude: Sequence[FramePrediction] = ()
                          ) -> list[FramePrediction]:
        """The saved predictions of ``frames`` (read back as from the output file), in their order,
        but for the frames of ``exclude`` (those this run predicted)."""
        skip = {p.frame for p in exclude}
        return [self._read[f.index] for f in frames if f.index in self._read and f.index not in skip]

    def finish(self, out: str | Path, frames: Sequence[Frame], tracks: Mapping[int, np.ndarray] | None = None,
               extra_settings: dict | None = None) -> int:
        """Write ``out`` with the predictions of ``frames`` (all taken or saved), then delete the folder's
        files, unless it holds saved frames that are not among ``frames`` (another frame range): those
        are kept for a later run. Releases the lock. Returns how many saved frames were kept that way.
        ``tracks``: per frame index, the (P,) track ids its people are written with (:func:`entry_with_tracks`);
        the file's ``settings`` are the run's, with ``extra_settings`` (e.g. the pipeline's config) added."""
        self.flush()
        have = {**self.done, **{int(e["frame"]): e for e in self._buffer}}
        missing = [f.index for f in frames if f.index not in have]
        if missing:
            raise RuntimeError(f"frames {missing[:5]} were neither predicted nor saved")
        cameras = list(frames[0].cameras.names) if frames else None
        tracks = tracks or {}
        settings = {**self.settings, **(extra_settings or {})}
        write_prediction_entries(out, [entry_with_tracks(have[f.index], tracks.get(f.index)) for f in frames],
                                 self.method, cameras, settings)
        kept = len(set(self.done) - {f.index for f in frames})
        if kept:
            self.close()
            return kept
        try:
            others = self._remove_own_files()
            if others:
                warnings.warn(f"wrote {out}; left {self.folder}, which holds files that are not dispose's "
                              f"({', '.join(others[:MAX_LISTED])})", stacklevel=2)
        except OSError as e:
            warnings.warn(f"wrote {out}, but could not remove {self.folder} ({e.strerror or e}); delete it",
                          stacklevel=2)
        finally:
            self.close()
        return 0

    def abandon(self) -> None:
        """After an interruption: keep the saved parts (release the lock), or remove the folder's files
        when nothing was saved."""
        try:
            if not self.done and self.folder.is_dir():
                self._remove_own_files()
        except OSError:
            pass
        finally:
            self.close()
