"""Crash-safe file and directory writes.

Every artefact the project writes (checkpoints, JSON reports, metric logs) goes through this
module so that an interrupted process or a full disk never leaves a half-written file where a
good one used to be:

* single files are written to a temporary sibling in the same directory, fsynced, then moved
  over the destination with ``os.replace`` (atomic on POSIX), and the directory is fsynced so
  the rename itself is durable;
* whole directories (checkpoints) are built in a temporary sibling directory and swapped in
  with :func:`replace_dir_atomic`;
* JSON-lines logs are appended one complete line per ``os.write`` call and fsynced; a failed
  append is rolled back so the log stays line-complete.

On any ``OSError`` (``ENOSPC``, ``EDQUOT``, ``EIO``, ...) the temporary file or directory is
removed and an :class:`AtomicWriteError` is raised. It is an ``OSError`` (``errno`` is kept)
whose message is one line naming the destination path.

All low-level writes go through :func:`_write_all`, which is the single place tests patch to
simulate a full disk.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import glob
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = [
    "AtomicWriteError",
    "write_bytes_atomic",
    "write_text_atomic",
    "write_json_atomic",
    "append_jsonl",
    "parse_jsonl",
    "read_jsonl",
    "write_new_file",
    "make_tmp_dir",
    "replace_dir_atomic",
    "recover_interrupted_replace",
    "remove_stale_temps",
    "remove_stale_file_temps",
    "write_target",
    "dumps_json",
]

PathLike = str | os.PathLike[str]

# Suffixes of the temporary siblings this module creates next to a destination ``name``:
# ``name.tmp-XXXX`` for files/directories being written, ``name.old-XXXX`` for the previous
# directory while it is being swapped out (only on filesystems without an atomic exchange).
TMP_MARK = ".tmp-"
OLD_MARK = ".old-"
# A temporary sibling of a single file older than this is a leftover of a writer that was
# killed (a write takes seconds at most); younger ones may belong to a writer still at work.
STALE_TEMP_AGE_S = 600.0


class AtomicWriteError(OSError):
    """A write failed; the destination still holds its previous contents (if it had any)."""


def _fail(path: PathLike, exc: OSError, what: str = "write") -> AtomicWriteError:
    """Build a one-line :class:`AtomicWriteError` for ``path`` from the underlying error."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    message = f"could not {what} {os.fspath(path)}: {reason}; previous contents left untouched"
    return AtomicWriteError(exc.errno, " ".join(message.split()))


# --------------------------------------------------------------------------------------------
# Low-level helpers
# --------------------------------------------------------------------------------------------


def _write_all(fd: int, data: bytes | memoryview) -> None:
    """Write every byte of ``data`` to ``fd`` (``os.write`` may write fewer bytes than asked)."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _fsync_dir(path: PathLike) -> None:
    """Make a rename/creation inside directory ``path`` durable (no-op where unsupported)."""
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:  # some filesystems refuse fsync on directories; nothing more we can do
        pass
    finally:
        os.close(fd)


def _write_fd(fd: int, data: bytes) -> None:
    """Write ``data`` to an open descriptor, fsync it and close it (closing even on error)."""
    try:
        _write_all(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def write_new_file(path: PathLike, data: bytes) -> None:
    """Create ``path`` (which must not exist), write ``data`` and fsync it.

    Not atomic by itself: use it only for files inside a temporary directory that is later
    published with :func:`replace_dir_atomic`. A partial file is removed on failure.
    """
    path = os.fspath(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as exc:
        raise _fail(path, exc, "create") from exc
    try:
        _write_fd(fd, data)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise _fail(path, exc) from exc


# --------------------------------------------------------------------------------------------
# Single files
# --------------------------------------------------------------------------------------------


def write_target(path: PathLike) -> Path:
    """Where a write to ``path`` lands: the file or directory a symlink points to (so saving
    through a link updates its target and keeps the link), else ``path`` itself."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


def remove_stale_file_temps(path: PathLike, min_age_s: float = STALE_TEMP_AGE_S) -> list[Path]:
    """Delete ``<path>.tmp-*`` files left by killed writers (older than ``min_age_s``)."""
    path = Path(path)
    removed = []
    now = time.time()
    for stale in path.parent.glob(glob.escape(path.name) + TMP_MARK + "*"):
        with contextlib.suppress(OSError):
            if stale.is_file() and not stale.is_symlink() and now - stale.stat().st_mtime > min_age_s:
                stale.unlink()
                removed.append(stale)
    return removed


def write_bytes_atomic(path: PathLike, data: bytes) -> None:
    """Atomically replace ``path`` with ``data`` (through a symlink: its target).

    After a crash or error ``path`` holds either its old contents or ``data``, never a mix.
    Temporary files of earlier writes to ``path`` that were killed are removed.
    """
    path = write_target(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + TMP_MARK, dir=parent)
    except OSError as exc:
        raise _fail(path, exc) from exc
    try:
        # mkstemp creates 0600 files; keep the mode of the file being replaced, else 0644.
        try:
            mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o644
        os.fchmod(fd, mode)
        _write_fd(fd, data)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise _fail(path, exc) from exc
    _fsync_dir(parent)
    remove_stale_file_temps(path)


def write_text_atomic(path: PathLike, text: str, encoding: str = "utf-8") -> None:
    """Atomically replace ``path`` with ``text``."""
    write_bytes_atomic(path, text.encode(encoding))


def dumps_json(obj: Any, *, allow_nan: bool = False) -> str:
    """The project's canonical JSON form: sorted keys, 2-space indent, trailing newline.

    ``allow_nan=False`` by default so files stay standard JSON (readable by browsers/JS); a
    NaN/inf value raises ``ValueError`` instead of producing ``NaN`` tokens.
    """
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=allow_nan) + "\n"


def write_json_atomic(path: PathLike, obj: Any, *, allow_nan: bool = False) -> None:
    """Atomically replace ``path`` with ``obj`` serialised by :func:`dumps_json`.

    Serialisation happens before anything touches the disk, so an unserialisable object
    leaves ``path`` untouched too.
    """
    write_text_atomic(path, dumps_json(obj, allow_nan=allow_nan))


def append_jsonl(path: PathLike, record: Any, *, allow_nan: bool = False) -> None:
    """Append ``record`` as one JSON line to ``path`` (created if missing), then fsync.

    Not atomic with respect to the whole file, but line-complete: the line is written with a
    single write loop, a failed append is truncated away, and if an earlier crash left a
    partial last line, a newline is inserted first so the new record starts on its own line
    (readers should skip lines that do not parse).
    """
    line = json.dumps(record, sort_keys=True, allow_nan=allow_nan, separators=(",", ":"))
    data = (line + "\n").encode("utf-8")
    path = os.fspath(path)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
    except OSError as exc:
        raise _fail(path, exc, "append to") from exc
    try:
        size = os.fstat(fd).st_size
        if size and os.pread(fd, 1, size - 1) != b"\n":
            data = b"\n" + data  # close a torn line left by an earlier crash
        try:
            _write_all(fd, data)
            os.fsync(fd)
        except OSError:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)  # roll back a partial line
            raise
    except OSError as exc:
        raise _fail(path, exc, "append to") from exc
    finally:
        os.close(fd)


def parse_jsonl(data: bytes) -> list[Any]:
    """Parse JSON-lines bytes, skipping blank lines and torn lines left by a crash."""
    records = []
    for line in data.decode("utf-8", errors="replace").splitlines():
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a partial line from an interrupted append (see append_jsonl)
    return records


def read_jsonl(path: PathLike) -> list[Any]:
    """Read a log written by :func:`append_jsonl` (see :func:`parse_jsonl`)."""
    return parse_jsonl(Path(path).read_bytes())


# --------------------------------------------------------------------------------------------
# Whole directories
# --------------------------------------------------------------------------------------------

_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _load_renameat2():
    """``renameat2`` from libc (Linux, glibc >= 2.28), or None where unavailable."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        func = libc.renameat2
    except (OSError, AttributeError):
        return None
    func.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    func.restype = ctypes.c_int
    return func


_renameat2 = _load_renameat2()


def _exchange(a: PathLike, b: PathLike) -> bool:
    """Atomically swap two existing paths. Returns False if the OS/filesystem cannot."""
    if _renameat2 is None:
        return False
    rc = _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
        return False  # unsupported by this kernel/filesystem: use the two-rename swap
    raise OSError(err, os.strerror(err), os.fspath(b))


def _fsync_tree(root: Path) -> None:
    """fsync every file and directory under ``root`` (files first, then their directories)."""
    for dirpath, _dirnames, filenames in os.walk(root, topdown=False):
        for name in filenames:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(dirpath)


def make_tmp_dir(final_dir: PathLike) -> Path:
    """Create an empty temporary sibling ``<final_dir>.tmp-XXXX`` to build a directory in."""
    final_dir = Path(final_dir)
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=final_dir.name + TMP_MARK, dir=final_dir.parent))
        os.chmod(tmp, 0o755)  # mkdtemp makes 0700; publish with the usual mode
        return tmp
    except OSError as exc:
        raise _fail(final_dir, exc, "create a temporary directory for") from exc


def recover_interrupted_replace(final_dir: PathLike) -> bool:
    """Undo a directory swap that was interrupted between its two renames.

    Only the fallback swap (filesystems without ``RENAME_EXCHANGE``) has such a window: the
    previous directory has been renamed to ``<final_dir>.old-XXXX`` but the new one not yet
    moved in. If ``final_dir`` is missing and such a backup exists, the backup is renamed back
    (the previous checkpoint is always complete; the new one may not have been). Returns True
    if something was restored.
    """
    final_dir = Path(final_dir)
    if final_dir.exists():
        return False
    backups = sorted(
        final_dir.parent.glob(glob.escape(final_dir.name) + OLD_MARK + "*"),
        key=lambda p: p.stat().st_mtime,
        reverse=True,
    )
    if not backups:
        return False
    try:
        os.rename(backups[0], final_dir)
    except OSError as exc:
        raise _fail(final_dir, exc, "restore previous directory") from exc
    _fsync_dir(final_dir.parent)
    return True


def remove_stale_temps(final_dir: PathLike) -> list[Path]:
    """Delete ``<final_dir>.tmp-*`` / ``<final_dir>.old-*`` leftovers of crashed writes.

    Assumes a single writer per destination (a concurrent writer's in-progress temporary
    directory would be deleted too). Call :func:`recover_interrupted_replace` first, so a
    backup that is the only surviving copy is restored rather than deleted. Returns the paths
    removed.
    """
    final_dir = Path(final_dir)
    removed = []
    for mark in (TMP_MARK, OLD_MARK):
        for stale in final_dir.parent.glob(glob.escape(final_dir.name) + mark + "*"):
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    stale.unlink()
            removed.append(stale)
    return removed


def replace_dir_atomic(tmp_dir: PathLike, final_dir: PathLike) -> None:
    """Publish the fully written directory ``tmp_dir`` as ``final_dir``.

    ``tmp_dir`` must be a sibling of ``final_dir`` (same filesystem, e.g. from
    :func:`make_tmp_dir`). Its contents are fsynced first. Then:

    * ``final_dir`` missing: one atomic ``rename``;
    * ``final_dir`` present, Linux: one atomic ``renameat2(RENAME_EXCHANGE)`` swap, then the
      old contents (now at ``tmp_dir``) are deleted;
    * otherwise: ``final_dir -> final_dir.old-XXXX``, ``tmp_dir -> final_dir``, delete the
      backup. A crash between the two renames leaves the previous directory complete at the
      backup path; :func:`recover_interrupted_replace` puts it back.

    On failure ``final_dir`` is unchanged; ``tmp_dir`` is left for the caller to remove.
    """
    tmp_dir, final_dir = Path(tmp_dir), Path(final_dir)
    if tmp_dir.parent.resolve() != final_dir.parent.resolve():
        raise ValueError(f"{tmp_dir} must be a sibling of {final_dir} for an atomic swap")
    try:
        _fsync_tree(tmp_dir)
        if not final_dir.exists():
            os.rename(tmp_dir, final_dir)
            _fsync_dir(final_dir.parent)
            return
        if _exchange(tmp_dir, final_dir):
            _fsync_dir(final_dir.parent)
            shutil.rmtree(tmp_dir, ignore_errors=True)  # now holds the previous contents
            return
        backup = Path(tempfile.mkdtemp(prefix=final_dir.name + OLD_MARK, dir=final_dir.parent))
        os.rmdir(backup)  # reserve a unique name only; rename needs it absent
        os.rename(final_dir, backup)
        try:
            os.rename(tmp_dir, final_dir)
        except OSError:
            os.rename(backup, final_dir)  # put the previous directory back
            raise
        _fsync_dir(final_dir.parent)
        shutil.rmtree(backup, ignore_errors=True)
    except OSError as exc:
        raise _fail(final_dir, exc, "replace directory") from exc
