"""One process per run folder: an exclusive `flock` on `<run folder>/owmm.lock`, taken before anything
moves. The file says who holds it (pid, host, start time), so a second process can say so and exit 2.

`flock` goes with the open file: the kernel drops it when the holder exits, however it exits (kill -9
included), so a stale lock file never blocks a restart. The file itself stays (removing it would let
a third process lock a fresh inode while a second still waits on the old one).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path

from agent.errors import LockedError
from agent.lifecycle import Lifecycle

log = logging.getLogger(__name__)

LOCK_NAME = "owmm.lock"


class RunLock(Lifecycle):
    """`open()` takes the lock (`LockedError` naming the holder if another process has it; `OSError`
    if the folder cannot be made or written); `close()` releases it."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / LOCK_NAME
        self._fd: int | None = None

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise LockedError(f"{self.path.parent} is in use by {holder}; stop that process first") from None
        except BaseException:
            os.close(fd)
            raise
        try:
            body = {"pid": os.getpid(), "host": socket.gethostname(), "started": _now_iso()}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(body) + "\n").encode(), 0)
            os.fsync(fd)
        except BaseException:
            os.close(fd)  # releases the lock too
            raise
        self._fd = fd
        log.debug("locked %s", self.path)

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _holder(fd: int) -> str:
    """Who the lock file says holds it; the holder writes it just after locking, so it may be empty."""
    raw = os.pread(fd, 4096, 0)
    try:
        body = json.loads(raw)
        return f"pid {int(body['pid'])} on {body['host']} since {body['started']}"
    except (ValueError, KeyError, TypeError):
        return "another process (it has not written its pid yet)"


def _now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime())
