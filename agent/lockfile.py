"""Exclusive `flock` locks on files: one process per run folder (`agent.service.runlock`), one controller
per device (the drivers). The file says who holds it (pid, host, start time), so a second process can
say so and exit 2.

`flock` goes with the open file: the kernel drops it when the holder exits, however it exits (kill -9
included), so a stale lock file never blocks a restart. The file itself stays (removing it would let
a third process lock a fresh inode while a second still waits on the old one).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import re
import socket
import time
from pathlib import Path

from agent.errors import LockedError
from agent.lifecycle import Lifecycle

log = logging.getLogger(__name__)


class FileLock(Lifecycle):
    """`open()` takes the lock on `path` (`LockedError` naming the holder if another process has it;
    `OSError` if the folder cannot be made or written); `close()` releases it. `what` names what the
    lock guards, for the refusal."""

    def __init__(self, path: Path, *, what: str) -> None:
        self.path = path
        self.what = what
        self._fd: int | None = None

    def _open(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise LockedError(f"{self.what} is in use by {holder}; stop that process first") from None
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


def default_lock_dir() -> Path:
    """Where the drivers lock their devices unless configured: $OWMM_LOCK_DIR, else /run/lock (FHS)."""
    return Path(os.environ.get("OWMM_LOCK_DIR") or "/run/lock")


def device_lock(lock_dir: Path, kind: str, address: str) -> FileLock:
    """The lock of one device (`kind` "can", "xarm"; `address` its channel or IP) in `lock_dir`; the
    file name keeps only [A-Za-z0-9._-] of the address."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", address)
    return FileLock(lock_dir / f"owmm-{kind}-{safe}.lock", what=f"{kind} device {address}")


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


__all__ = ["FileLock", "default_lock_dir", "device_lock"]
