"""One writer per run directory: an exclusive lock that the operating system releases when its process dies.

``rlhf run`` and ``rlhf STAGE`` hold ``DIR/.lock`` (``fcntl.flock``, exclusive, non-blocking) for as long as they
write; the file holds the writer's process id. A second writer fails at once, naming the directory and that
process; a killed writer leaves the file behind but not the lock, so the next run takes it. Readers (``rlhf
status``, ``rlhf report`` of a finished run) take no lock; ``holder`` tells them whether a writer is at work.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO, Any

LOCK_FILE = ".lock"


class DirectoryLocked(RuntimeError):
    """Another process is writing the run directory."""


def _holder_pid(path: Path) -> str:
    try:
        return path.read_text().strip() or "unknown"
    except OSError:
        return "unknown"


def _refusal(out: Path, pid: str) -> DirectoryLocked:
    return DirectoryLocked(f"{out}: another rlhf run is writing this directory (process {pid}); wait for it to "
                           "finish or choose another --out")


def refuse_if_held(out: Path) -> None:
    """Raise ``DirectoryLocked`` when another process holds ``out``'s lock (a check before reading its stages)."""
    if (pid := holder(out)) is not None:
        raise _refusal(out, pid)


class RunLock:
    """``with RunLock(out):`` holds the exclusive writer's lock of run directory ``out`` (created if needed)."""

    def __init__(self, out: Path) -> None:
        self.out, self.path = out, out / LOCK_FILE
        self._f: IO[Any] | None = None

    def __enter__(self) -> RunLock:
        self.out.mkdir(parents=True, exist_ok=True)
        f = open(self.path, "a+")  # held open for as long as the lock is held
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise _refusal(self.out, _holder_pid(self.path)) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._f = f
        return self

    def __exit__(self, *exc: object) -> None:
        if self._f is not None:
            fcntl.flock(self._f.fileno(), fcntl.LOCK_UN)
            self._f.close()
            self._f = None


def holder(out: Path) -> str | None:
    """The process id of the writer holding ``out``'s lock, or None when no writer is at work (nothing is taken)."""
    path = out / LOCK_FILE
    if not path.is_file():
        return None
    with open(path) as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _holder_pid(path)
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return None
