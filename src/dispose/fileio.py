"""Atomic file writes: nothing is half-written when a run is interrupted.

Every writer goes to a temporary file beside the target, flushes and fsyncs it, and
only then renames it over the target (``os.replace`` is atomic on POSIX).
Folder locks use ``fcntl.flock`` on POSIX and ``msvcrt.locking`` on Windows.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import BinaryIO, Callable

from dispose.errors import DisposeInputError

try:  # POSIX
    import fcntl
except ImportError:  # Windows: the package must still import there
    fcntl = None

LOCK_FILE = "lock"  # held (fcntl.flock; msvcrt.locking on Windows) by the run writing a folder
NO_LOCKING = (errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP)  # flock unsupported (some NFS mounts)
HELD_ELSEWHERE_WINDOWS = (errno.EACCES, errno.EDEADLK)  # msvcrt.locking's errors for a region another process holds


def _lock_exclusive_now(fd: int) -> None:
    """Lock the open file ``fd`` exclusively without waiting: BlockingIOError when another holder has it,
    another OSError when the filesystem cannot lock. The lock goes with the descriptor (a killed run holds nothing)."""
    if fcntl is not None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return
    import msvcrt  # Windows
    try:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)  # the first byte; a region past the end of the file may be locked
    except OSError as e:
        if e.errno in HELD_ELSEWHERE_WINDOWS:
            raise BlockingIOError(e.errno, e.strerror) from e
        raise


WINDOWS = os.name == "nt"
# os.fsync needs a descriptor open for writing on Windows (EBADF otherwise); POSIX flushes through a read-only one
FSYNC_OPEN_FLAGS = os.O_RDWR if WINDOWS else os.O_RDONLY


def fsync_path(path: str | Path) -> None:
    """Flush a file to disk (an error is raised: e.g. a full disk), or a directory's entries (best effort: some
    systems cannot open or flush directories, Windows among them)."""
    if os.path.isdir(path):
        try:
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)
        return
    fd = os.open(path, FSYNC_OPEN_FLAGS)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def plain_permissions(path: str | Path) -> None:
    """Give a temporary file or folder (``tempfile.mkstemp`` / ``mkdtemp``: owner only) the
    permissions a plain ``open`` / ``mkdir`` would give it (0666 / 0777 less the umask)."""
    os.chmod(path, (0o777 if os.path.isdir(path) else 0o666) & ~_umask())


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, fsync it, then rename it over ``path``.

    The file gets the permissions of a plain ``open(path, "w")`` (0666 less the umask), not the
    owner-only ones of the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        plain_permissions(tmp)
        fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and not e.filename:  # e.g. "No space left on device" from a write: name the file
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise


class _DuplicateKey(ValueError):
    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    """``object_pairs_hook`` that refuses a key given twice in one object (json keeps the last silently)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def read_utf8_text(path: str | Path, fix: str = "save it as UTF-8") -> str:
    """The text of ``path`` as UTF-8 (a byte-order mark is skipped); UTF-16 or other non-UTF-8 bytes are a
    :class:`DisposeInputError` naming the file, with ``fix``. OSError (missing file ...) is left to the caller."""
    path = Path(path)
    raw = path.read_bytes()
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise DisposeInputError("is UTF-16 text, not UTF-8", file=path, fix=fix)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DisposeInputError(f"is not UTF-8 text ({e.reason} at byte {e.start})", file=path, fix=fix) from None


def read_json(path: str | Path, fix: str) -> object:
    """The JSON document of ``path`` (:func:`read_utf8_text`); an object that gives a key twice or text that is
    not JSON is a :class:`DisposeInputError` naming the file, with ``fix`` for the latter."""
    text = read_utf8_text(path)
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except _DuplicateKey as e:
        raise DisposeInputError(f"gives the key {e.key!r} twice in one object (which one is meant?)", file=path,
                                field=e.key, fix="keep one value per key") from None
    except json.JSONDecodeError as e:
        raise DisposeInputError(f"not valid JSON ({e})", file=path, fix=fix) from None


def lock_folder(folder: str | Path, busy: str, field: str, fix: str) -> int:
    """Take the exclusive lock of ``folder`` (its ``lock`` file, created if needed; :func:`_lock_exclusive_now`,
    so a killed run holds nothing) and return the descriptor to :func:`unlock`; another holder: a
    :class:`DisposeInputError` saying ``busy``, naming ``field`` with ``fix``."""
    fd = os.open(Path(folder) / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        _lock_exclusive_now(fd)
    except BlockingIOError:
        os.close(fd)
        raise DisposeInputError(busy, file=folder, field=field, fix=fix) from None
    except OSError as e:
        if e.errno not in NO_LOCKING:
            os.close(fd)
            raise
        warnings.warn(f"{folder}: this filesystem cannot lock files ({e.strerror}), so a second run writing the same "
                      "folder at the same time would not be refused: run one at a time there", stacklevel=3)
    return fd


def unlock(fd: int | None) -> None:
    """Release a lock of :func:`lock_folder` (None: nothing to release)."""
    if fd is not None:
        os.close(fd)


def unlock_and_remove(folder: str | Path, fd: int | None) -> None:
    """Release the lock of :func:`lock_folder` and delete the ``lock`` file. On POSIX the file goes while the
    lock is still held (no other run can take it in between); Windows cannot delete an open file, so
    there the lock is released first."""
    path = Path(folder) / LOCK_FILE
    if WINDOWS:
        unlock(fd)
        path.unlink(missing_ok=True)
    else:
        path.unlink(missing_ok=True)
        unlock(fd)


# the random part tempfile gives the names of atomic_write's files and save_checkpoint's folders
_RANDOM = "[a-z0-9_]{8}"


def remove_stale_temporaries(folder: str | Path, targets: str, checkpoint_folders: bool = False) -> list[str]:
    r"""Delete what writers killed mid-write left in ``folder``: the temporary files ``.<target>.<random>.tmp``
    of :func:`atomic_write` for the targets that the regular expression ``targets`` matches (e.g.
    ``r"part_\d{6}\.json"``) and, with ``checkpoint_folders``, the ``.tmp-step_<8 digits>-<random>`` folders
    of checkpoint saves. Nothing else is touched. Call it only while holding the folder's lock (no writer of
    it is running). Returns the names removed."""
    folder = Path(folder)
    files = re.compile(rf"\.(?:{targets})\.{_RANDOM}\.tmp")
    folders = re.compile(rf"\.tmp-step_\d{{8}}-{_RANDOM}")
    removed = []
    try:
        entries = sorted(folder.iterdir())
    except OSError:
        return []
    for entry in entries:
        try:
            if files.fullmatch(entry.name) and entry.is_file() and not entry.is_symlink():
                entry.unlink()
            elif checkpoint_folders and folders.fullmatch(entry.name) and entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                continue
            removed.append(entry.name)
        except OSError:
            pass  # not ours to fight over: it stays, as before
    return removed


def atomic_write_stream(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Like :func:`atomic_write`, for writers that take an open binary file object."""
    def _write(tmp: str) -> None:
        with open(tmp, "wb") as f:
            write(f)
    atomic_write(path, _write)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_stream(path, lambda f: f.write(text.encode("utf-8")))


def files_below(path: str | Path) -> list[Path]:
    """Every file under ``path`` (recursively, sorted); ``[path]`` when it is a file."""
    d = Path(path)
    return sorted(p for p in d.rglob("*") if p.is_file()) if d.is_dir() else [d]


def file_stats(files: list[Path], names: list[str]) -> list[list]:
    """``[name, size in bytes, mtime_ns]`` of each file: what runs store to notice later edits."""
    out = []
    for f, name in zip(files, names):
        st = Path(f).stat()
        out.append([name, st.st_size, st.st_mtime_ns])
    return out


def file_stats_in(value) -> dict[str, list]:
    """name -> [bytes, mtime_ns] of every file-stats list (``[[name, bytes, mtime_ns], ...]``) in a setting."""
    if isinstance(value, dict):
        return {k: v for item in value.values() for k, v in file_stats_in(item).items()}
    if isinstance(value, list) and value and all(isinstance(x, list) and len(x) == 3 and isinstance(x[0], str)
                                                 for x in value):
        return {x[0]: x[1:] for x in value}
    return {}


def changed_files(was, now) -> list[str]:
    """The files whose stats differ between two values of a setting (lists of :func:`file_stats`, possibly
    nested in dicts): ``name changed|added|removed``."""
    a, b = file_stats_in(was), file_stats_in(now)
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            out.append(f"{k} {'added' if k not in a else 'removed' if k not in b else 'changed'}")
    return out


def tree_digest(root: str | Path, suffixes: tuple[str, ...]) -> str:
    """SHA-256 over the relative paths and bytes of the files under ``root`` ending in ``suffixes``
    (sorted): changes when any of them does."""
    root = Path(root)
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file() and p.name.endswith(suffixes)):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()
