"""A training run's folder OUT/: one writer at a time, its metric log, and what a fresh start
or a resume may find there.

    OUT/run.lock      an OS file lock (fcntl.flock) held by the one process training into OUT;
                      it holds that process's pid, so a second process can name the holder
    OUT/metrics.jsonl one JSON object per evaluation, env_steps strictly increasing
    OUT/resume/       the resume state (see run_checkpoints.py)

The lock is advisory and released by the kernel when its holder exits, however it exits
(kill -9 included), so a crashed run never leaves a stale lock behind.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
from pathlib import Path

from ..atomic_io import append_jsonl, write_text_atomic
from ..metrics_log import METRICS, read_metrics

LOCK = "run.lock"
RESUME = "resume"


class RunFolderError(ValueError):
    """A run folder cannot be used as asked; ``str()`` is one line naming the folder."""


def check_writable_folder(out: str | Path) -> Path:
    """Fail now, with one line, when ``out`` cannot become a writable directory (a file on its
    path, no permission), rather than after minutes of work."""
    out = Path(out)
    for parent in [out, *out.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise RunFolderError(f"{out}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise RunFolderError(f"{out}: {parent} is not writable")
            return out
    return out


class RunFolder:
    """The run folder of one Trainer. ``lock()`` makes this process its only writer."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.metrics = self.out / METRICS
        self._lock_fd: int | None = None
        self._last_step: int | None = None  # env_steps of the last record in metrics.jsonl

    # ------------------------------------------------------------------ one writer
    @property
    def locked(self) -> bool:
        return self._lock_fd is not None

    def lock(self) -> None:
        """Take OUT/run.lock, or raise at once naming the pid of the process that holds it."""
        if self._lock_fd is not None:
            return
        check_writable_folder(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / LOCK
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunFolderError(
                    f"{self.out} is in use by another training process "
                    f"(pid {holder}, holding {path}); one writer per run folder"
                ) from None
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    # ------------------------------------------------------------------ what is there
    def has_resume_state(self) -> bool:
        return (self.out / RESUME / "manifest.json").exists()

    def metric_records(self) -> list[dict]:
        return read_metrics(self.out)

    def check_fresh_start(self, restart: bool = False) -> None:
        """A new run may start only in a folder without metric records: records there belong to
        an earlier run (one killed before its first resume state, say), and a new run would log
        every step again after them. With ``restart`` the earlier run's metrics, model/, best/
        and resume/ are removed and the run starts clean."""
        records = self.metric_records()
        if not records and not self.has_resume_state():
            return
        if not restart:
            what = (
                f"a resume state ({self.out / RESUME})"
                if self.has_resume_state()
                else f"{len(records)} metric records in {self.metrics} and no resume state"
            )
            raise RunFolderError(
                f"{self.out} holds {what} of an earlier run; continue it with "
                f"--resume, or start clean there with --restart"
            )
        for sub in (RESUME, "model", "best"):
            shutil.rmtree(self.out / sub, ignore_errors=True)
        self.metrics.unlink(missing_ok=True)
        self._last_step = None

    # ------------------------------------------------------------------ metrics.jsonl
    def append_metrics(self, record: dict) -> None:
        """Append one evaluation; its env_steps must exceed every step already logged."""
        if self._last_step is None:
            records = self.metric_records()
            self._last_step = records[-1].get("env_steps", -1) if records else -1
        step = record["env_steps"]
        if step <= self._last_step:
            raise RunFolderError(
                f"{self.metrics}: step {step:,} is already logged (last step {self._last_step:,}); one record per step"
            )
        append_jsonl(self.metrics, record)
        self._last_step = step

    def trim_metrics(self, env_steps: int) -> None:
        """Drop metric records written after ``env_steps`` (the resumed state): they are redone."""
        if self.metrics.exists():
            # one record per step: where a step was logged twice, the later record counts
            by_step = {r.get("env_steps", 0): r for r in self.metric_records()}
            kept = [by_step[s] for s in sorted(by_step) if s <= env_steps]
            write_text_atomic(self.metrics, "".join(_jsonl_line(r) for r in kept))
        self._last_step = None


def _jsonl_line(record: dict) -> str:
    import json

    return json.dumps(record, sort_keys=True, separators=(",", ":")) + "\n"
