"""One sweep per results directory: an exclusive ``flock`` on ``RESULTS/.lock``.

The kernel drops a ``flock`` when the process holding it dies, however it dies, so a SIGKILLed
or crashed sweep never leaves a stale lock behind, and there is no pid file to clean up. The
file's *content* (pid, host, start time) is only a label for the error message.

On shared storage: Linux NFS clients implement ``flock`` with NFS byte-range locks (since kernel
2.6.12), so two sweeps on different nodes exclude each other there too; some parallel
filesystems (e.g. Lustre mounted without ``-o flock``) do not, so run a grid's sweep from one
place at a time there.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from pathlib import Path
from types import TracebackType

from iamx.runner.manifest import now_iso

__all__ = ["LOCK", "ResultsLock", "ResultsLocked", "lock_holder"]

LOCK = ".lock"


class ResultsLocked(RuntimeError):
    """Another sweep holds the results directory."""


class ResultsLock:
    """Context manager holding ``RESULTS/.lock`` exclusively (non-blocking: refuses at once)."""

    def __init__(self, results: str | os.PathLike[str]) -> None:
        self.path = Path(results) / LOCK
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ResultsLocked(
                f"{self.path.parent} is in use by another sweep ({lock_holder(self.path)}); wait "
                "for it to finish, stop it, or give this one another results directory (--out DIR)"
            ) from None
        # Label the lock for the message above; the lock itself is the flock, not this text.
        label = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": now_iso()})
        os.ftruncate(fd, 0)
        os.pwrite(fd, label.encode() + b"\n", 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            # Leave the file (removing it would race a sweep that has just opened it); empty
            # its label so nobody reads a finished sweep's pid as the holder.
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> ResultsLock:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()


def lock_holder(path: str | os.PathLike[str]) -> str:
    """ "pid 123 on host h, since …" from a lock file, for messages; "pid unknown" if unlabelled."""
    try:
        info = json.loads(Path(path).read_text())
        return f"pid {info['pid']} on host {info['host']}, since {info['since']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "pid unknown: the holder has not labelled the lock yet"


def is_locked(results: str | os.PathLike[str]) -> str | None:
    """The holder's label if a sweep holds `results` now, else None (takes no lock)."""
    path = Path(results) / LOCK
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return lock_holder(path)
    finally:
        os.close(fd)  # closing drops the shared lock if we got it
    return None
