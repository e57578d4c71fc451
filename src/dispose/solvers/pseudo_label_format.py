"""The pseudo-label file format: versioned, pickle-free, written atomically, resumable.

Format ``dispose-pseudo-labels`` version 1 (see ``docs/pseudo_labels.md``): a directory with

- ``index.json``: ``{"format", "version", "joint_set", "num_joints", "num_views",
  "camera_names", "config", "chunks": [{"file", "num_frames", "first_frame", "last_frame"}]}``;
- one ``chunk_XXXXXX.npz`` per chunk of frames (``numpy.savez``, read with
  ``allow_pickle=False``), holding, for F frames, D detections and Q people:
  ``frame_index (F,) int64``, ``det_count (F, V) int64``, ``det_poses (D, J, 3) float32``
  (curated 2D pseudo-poses, px + score, frame-major then view-major),
  ``person_count (F,) int64``, ``correspondences (Q, V) int64`` (detection index within
  the view, -1 = dustbin), ``poses3d (Q, J, 3) float32`` (world mm), ``joint_conf (Q, J)
  float32``, ``person_valid (Q,) bool`` (passed the anatomical filter), ``person_score
  (Q,) float32`` (association score).

Chunks are written to a temporary file, then moved in place with ``os.replace``, then the
index is rewritten the same way, so an interrupted run leaves a consistent directory;
:class:`PseudoLabelWriter` resumes by skipping the frames the index already lists.
"""
from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dispose.configio import changed_keys
from dispose.errors import DisposeInputError
from dispose.fileio import atomic_write_stream, atomic_write_text, lock_folder, remove_stale_temporaries, unlock

FORMAT_NAME = "dispose-pseudo-labels"
FORMAT_VERSION = 1
INDEX_FILE = "index.json"
NUM_JOINTS = 15
_FIELDS = ("frame_index", "det_count", "det_poses", "person_count", "correspondences", "poses3d", "joint_conf",
           "person_valid", "person_score")


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class PseudoLabelFrame:
    """Pseudo-labels of one frame.

    Attributes:
        index: the frame's index (unique within a pseudo-label directory).
        poses2d: V arrays (N_v, 15, 3), curated 2D pseudo-poses (px, score).
        correspondences: (P, V) int64 detection index per view, -1 = dustbin.
        poses3d: (P, 15, 3) world mm.
        joint_conf: (P, 15) per-joint confidence (0 = missing).
        person_valid: (P,) bool, passed the anatomical filter.
        person_score: (P,) association score.
    """

    index: int
    poses2d: tuple[np.ndarray, ...]
    correspondences: np.ndarray
    poses3d: np.ndarray
    joint_conf: np.ndarray
    person_valid: np.ndarray
    person_score: np.ndarray


@dataclass(frozen=True)
class PseudoLabels:
    """All frames of a pseudo-label directory, stored flat (see the module docstring)."""

    path: Path
    num_views: int
    camera_names: tuple[str, ...]
    config: dict
    frame_index: np.ndarray
    det_count: np.ndarray
    det_poses: np.ndarray
    person_count: np.ndarray
    correspondences: np.ndarray
    poses3d: np.ndarray
    joint_conf: np.ndarray
    person_valid: np.ndarray
    person_score: np.ndarray

    def __len__(self) -> int:
        return int(self.frame_index.shape[0])

    def position(self, index: int) -> int:
        """Position (0..F-1) of the frame with index ``index``."""
        hits = np.nonzero(self.frame_index == index)[0]
        if not len(hits):
            raise KeyError(f"frame {index} is not in {self.path}")
        return int(hits[0])

    def frame(self, k: int) -> PseudoLabelFrame:
        """The k-th stored frame (use :meth:`position` to look a frame index up)."""
        det_start = int(self.det_count[:k].sum())
        p0 = int(self.person_count[:k].sum())
        p1 = p0 + int(self.person_count[k])
        bounds = det_start + np.concatenate([[0], np.cumsum(self.det_count[k])])
        poses2d = tuple(self.det_poses[bounds[v]:bounds[v + 1]] for v in range(self.num_views))
        return PseudoLabelFrame(int(self.frame_index[k]), poses2d, self.correspondences[p0:p1], self.poses3d[p0:p1],
                                self.joint_conf[p0:p1], self.person_valid[p0:p1], self.person_score[p0:p1])


# --------------------------------------------------------------------------- writing
NOT_RECORDED = "(not recorded)"  # how config_differences shows a key that one side lacks
MAX_LISTED = 3  # ours: differences named in the writer's error message
SHORT_REPR = 60  # ours: characters of a value shown in that message


def config_differences(old: Any, new: Any, path: str = "config") -> list[tuple[str, Any, Any]]:
    """``(dotted key, old value, new value)`` for every leaf where two JSON configs differ, in the
    stored (``old``) key order, a key that one side lacks shown as :data:`NOT_RECORDED`."""
    return changed_keys(old, new, path, missing=NOT_RECORDED, stored_order=True)


def short_repr(value: Any) -> str:
    """``repr(value)``, cut to :data:`SHORT_REPR` characters (for error messages)."""
    text = repr(value)
    return text if len(text) <= SHORT_REPR else text[:SHORT_REPR] + "..."


def read_index(path: str | Path) -> dict:
    """The validated ``index.json`` of a pseudo-label directory (without reading the chunks)."""
    index_path = Path(path) / INDEX_FILE
    try:
        index = json.loads(index_path.read_text())
    except FileNotFoundError:
        raise DisposeInputError("no pseudo-label index", file=index_path,
                                fix="point to a directory written by PseudoLabelWriter") from None
    except json.JSONDecodeError as e:
        raise DisposeInputError(f"not valid JSON ({e})", file=index_path, fix="regenerate the pseudo-labels") from None
    if index.get("format") != FORMAT_NAME:
        raise DisposeInputError(f"format is {index.get('format')!r}, expected {FORMAT_NAME!r}", file=index_path,
                                field="format", fix="point to a directory written by PseudoLabelWriter")
    if index.get("version") != FORMAT_VERSION:
        raise DisposeInputError(f"version {index.get('version')!r}, this reader reads version {FORMAT_VERSION}",
                                file=index_path, field="version",
                                fix="regenerate the pseudo-labels with this version of dispose")
    for key in ("num_views", "num_joints", "chunks"):
        if key not in index:
            raise DisposeInputError("missing", file=index_path, field=key, fix="regenerate the pseudo-labels")
    return index


class PseudoLabelWriter:
    """Append :class:`PseudoLabelFrame` records to a pseudo-label directory, chunk by chunk.

    Args:
        path: the directory (created if needed).
        num_views: V.
        camera_names: optional V names, stored for reference.
        config: JSON-serialisable generation settings, stored in the index.
        chunk_size: frames per chunk file.
        resume: keep the frames already written (and skip them); False deletes the chunks the
            existing index lists and starts over.
    """

    def __init__(self, path: str | Path, num_views: int, camera_names: Sequence[str] = (), config: dict | None = None,
                 chunk_size: int = 256, resume: bool = True):
        self.path = Path(path)
        self.chunk_size = chunk_size
        self._buffer: list[PseudoLabelFrame] = []
        if self.path.exists() and not self.path.is_dir():
            raise DisposeInputError("exists and is not a directory", file=self.path, field="path",
                                    fix="write the pseudo-labels to a directory")
        self.path.mkdir(parents=True, exist_ok=True)
        # one writer at a time (two runs on one folder overwrote each other's chunks and index); release: close()
        self._lock = lock_folder(self.path, "another dispose pseudo-label run is writing this folder now", "--out",
                                 "wait until it has finished, or write to another --out")
        try:
            remove_stale_temporaries(self.path, rf"chunk_\d{{6}}\.npz|{re.escape(INDEX_FILE)}")  # a killed run's
            self._open_index(num_views, camera_names, config, resume)
        except BaseException:
            unlock(self._lock)
            self._lock = None
            raise

    def _open_index(self, num_views: int, camera_names: Sequence[str], config: dict | None, resume: bool) -> None:
        if (self.path / INDEX_FILE).exists():
            index = read_index(self.path)
            if not resume:  # start over: whatever the old labels were (rig included)
                for chunk in index["chunks"]:
                    (self.path / chunk["file"]).unlink(missing_ok=True)
                index["chunks"] = []
                index["num_views"] = num_views
            if index["num_views"] != num_views:
                raise DisposeInputError(f"existing pseudo-labels have {index['num_views']} views, not {num_views}",
                                        file=self.path / INDEX_FILE, field="num_views",
                                        fix="write to another directory, or start over (resume=False; "
                                            "`dispose pseudo-label --no-resume`)")
        else:
            index = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "joint_set": "panoptic15",
                     "num_joints": NUM_JOINTS, "num_views": num_views, "chunks": []}
        new_config = json.loads(json.dumps(config)) if config is not None else index.get("config", {})
        diffs = config_differences(index.get("config", {}), new_config)
        if index["chunks"] and diffs:
            listed = "; ".join(f"{k} was {short_repr(a)}, now {short_repr(b)}" for k, a, b in diffs[:MAX_LISTED])
            raise DisposeInputError(f"existing pseudo-labels were generated with other settings ({listed})",
                                    file=self.path / INDEX_FILE, field=diffs[0][0],
                                    fix="resume with the same settings, write elsewhere, or start over "
                                        "(resume=False; `dispose pseudo-label --no-resume`)")
        index["camera_names"] = list(camera_names) or index.get("camera_names", [])
        index["config"] = new_config
        self._index = index
        self.written: set[int] = set()
        for chunk in index["chunks"]:
            self.written.update(int(i) for i in load_chunk(self.path / chunk["file"])["frame_index"])
        self._write_index()

    @property
    def num_views(self) -> int:
        return int(self._index["num_views"])

    def __contains__(self, index: int) -> bool:
        return index in self.written or any(f.index == index for f in self._buffer)

    def add(self, frame: PseudoLabelFrame) -> None:
        """Buffer one frame; a full buffer is flushed to a new chunk."""
        if frame.index in self:
            raise DisposeInputError(f"frame {frame.index} is already written", file=self.path, field="index",
                                    fix="frame indices must be unique within a pseudo-label directory")
        _validate_frame(frame, self.num_views)
        self._buffer.append(frame)
        if len(self._buffer) >= self.chunk_size:
            self.flush()

    def flush(self) -> None:
        """Write the buffered frames as one chunk (atomically), then update the index."""
        if not self._buffer:
            return
        arrays = _pack(self._buffer, self.num_views)
        k = max((int(c["file"][6:12]) for c in self._index["chunks"]), default=-1) + 1
        name = f"chunk_{k:06d}.npz"
        atomic_write_stream(self.path / name, lambda f: np.savez(f, **arrays))
        self._index["chunks"].append({"file": name, "num_frames": len(self._buffer),
                                      "first_frame": int(arrays["frame_index"][0]),
                                      "last_frame": int(arrays["frame_index"][-1])})
        self._write_index()
        self.written.update(f.index for f in self._buffer)
        self._buffer = []

    def close(self) -> None:
        """Write the buffered frames and release the folder's lock."""
        try:
            self.flush()
        finally:
            unlock(self._lock)
            self._lock = None

    def __enter__(self) -> "PseudoLabelWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write_index(self) -> None:
        text = json.dumps(self._index, indent=1)
        atomic_write_text(self.path / INDEX_FILE, text)


def _validate_frame(frame: PseudoLabelFrame, V: int) -> None:
    P = frame.correspondences.shape[0] if frame.correspondences.ndim == 2 else -1
    ok = (len(frame.poses2d) == V and all(p.ndim == 3 and p.shape[1:] == (NUM_JOINTS, 3) for p in frame.poses2d)
          and frame.correspondences.shape == (P, V) and frame.poses3d.shape == (P, NUM_JOINTS, 3)
          and frame.joint_conf.shape == (P, NUM_JOINTS) and frame.person_valid.shape == (P,)
          and frame.person_score.shape == (P,))
    if not ok:
        raise DisposeInputError(f"frame {frame.index} has inconsistent shapes", field="PseudoLabelFrame",
                                fix=f"poses2d: {V} x (N_v, 15, 3); correspondences (P, {V}); poses3d (P, 15, 3); "
                                    "joint_conf (P, 15); person_valid, person_score (P,)")
    counts = np.array([p.shape[0] for p in frame.poses2d])
    c = frame.correspondences
    if ((c < -1) | (c >= counts[None, :])).any():
        raise DisposeInputError(f"frame {frame.index}: a correspondence points past a view's detections",
                                field="correspondences", fix="use indices within each view, -1 for none")


def _cat(arrays: list[np.ndarray], tail: tuple[int, ...], dtype) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype).reshape(-1, *tail) if arrays else np.zeros((0, *tail), dtype)


def _pack(frames: Sequence[PseudoLabelFrame], V: int) -> dict[str, np.ndarray]:
    return {
        "frame_index": np.array([f.index for f in frames], dtype=np.int64),
        "det_count": np.array([[p.shape[0] for p in f.poses2d] for f in frames], dtype=np.int64).reshape(-1, V),
        "det_poses": _cat([p for f in frames for p in f.poses2d], (NUM_JOINTS, 3), np.float32),
        "person_count": np.array([f.correspondences.shape[0] for f in frames], dtype=np.int64),
        "correspondences": _cat([f.correspondences for f in frames], (V,), np.int64),
        "poses3d": _cat([f.poses3d for f in frames], (NUM_JOINTS, 3), np.float32),
        "joint_conf": _cat([f.joint_conf for f in frames], (NUM_JOINTS,), np.float32),
        "person_valid": _cat([f.person_valid for f in frames], (), bool),
        "person_score": _cat([f.person_score for f in frames], (), np.float32),
    }


# --------------------------------------------------------------------------- reading
START_OVER_FIX = ("label the frames again from scratch (`dispose pseudo-label ... --no-resume`, or "
                  "PseudoLabelWriter(resume=False)), or write them to another folder")


def load_chunk(file: Path) -> dict[str, np.ndarray]:
    """The arrays of one chunk file; a missing, truncated or foreign file is a :class:`DisposeInputError`."""
    if not file.is_file():
        raise DisposeInputError("chunk listed in the index is missing", file=file, fix=START_OVER_FIX)
    try:
        with np.load(file, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:  # np.load's errors for a damaged file
        raise DisposeInputError(f"unreadable chunk ({type(e).__name__}: {e})", file=file, fix=START_OVER_FIX) from None


def _check_chunk(z: dict[str, np.ndarray], file: Path, V: int) -> None:
    missing = [k for k in _FIELDS if k not in z]
    if missing:
        raise DisposeInputError(f"missing arrays {missing}", file=file, fix="regenerate the pseudo-labels")
    F, D, Q = len(z["frame_index"]), int(z["det_count"].sum()), int(z["person_count"].sum())
    expected = {"frame_index": (F,), "det_count": (F, V), "det_poses": (D, NUM_JOINTS, 3), "person_count": (F,),
                "correspondences": (Q, V), "poses3d": (Q, NUM_JOINTS, 3), "joint_conf": (Q, NUM_JOINTS),
                "person_valid": (Q,), "person_score": (Q,)}
    for key, shape in expected.items():
        if z[key].shape != shape:
            raise DisposeInputError(f"shape {z[key].shape}, expected {shape}", file=file, field=key,
                                    fix="regenerate the pseudo-labels")
    counts = np.repeat(z["det_count"], z["person_count"], axis=0)  # (Q, V)
    if ((z["correspondences"] < -1) | (z["correspondences"] >= counts)).any():
        raise DisposeInputError("an index points past its view's detections", file=file, field="correspondences",
                                fix="regenerate the pseudo-labels")


def _check_listing(chunk: dict, frame_index: np.ndarray, index_file: Path) -> None:
    """The index's entry of a chunk must describe the chunk (an edited or swapped file is refused)."""
    held = {"num_frames": int(frame_index.shape[0]),
            "first_frame": int(frame_index[0]) if frame_index.size else None,
            "last_frame": int(frame_index[-1]) if frame_index.size else None}
    for key, value in held.items():
        if chunk.get(key) != value:
            raise DisposeInputError(f"lists {chunk['file']} with {key} {chunk.get(key)!r}, the chunk holds {value!r}",
                                    file=index_file, field=f"chunks.{key}", fix=START_OVER_FIX)


def read_pseudo_labels(path: str | Path) -> PseudoLabels:
    """Read and validate a pseudo-label directory (raises :class:`DisposeInputError` on bad files)."""
    path = Path(path)
    index = read_index(path)
    V = int(index["num_views"])
    if index["num_joints"] != NUM_JOINTS:
        raise DisposeInputError(f"num_joints {index['num_joints']}, expected {NUM_JOINTS}", file=path / INDEX_FILE,
                                field="num_joints", fix="regenerate the pseudo-labels")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in _FIELDS}
    for chunk in index["chunks"]:
        file = path / chunk["file"]
        z = load_chunk(file)
        _check_chunk(z, file, V)
        _check_listing(chunk, z["frame_index"], path / INDEX_FILE)
        for k in _FIELDS:
            parts[k].append(z[k])
    empty = _pack([], V)
    arrays = {k: (np.concatenate(v) if v else empty[k]) for k, v in parts.items()}
    if len(np.unique(arrays["frame_index"])) != len(arrays["frame_index"]):
        raise DisposeInputError("duplicate frame indices", file=path, field="frame_index",
                                fix="regenerate the pseudo-labels")
    return PseudoLabels(path=path, num_views=V, camera_names=tuple(index.get("camera_names", ())),
                        config=index.get("config", {}), **arrays)
