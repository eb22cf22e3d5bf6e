"""One process per run folder: an exclusive lock (`agent.lockfile`) on `<run folder>/owmm.lock`, taken
before anything moves; a second process on the folder gets `LockedError` naming the holder, exit 2."""

from __future__ import annotations

from pathlib import Path

from agent.lockfile import FileLock

LOCK_NAME = "owmm.lock"


class RunLock(FileLock):
    """`open()` takes the run folder's lock; `close()` releases it."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__(run_dir / LOCK_NAME, what=str(run_dir))
