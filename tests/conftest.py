"""Suite-wide fixtures: every test must leave no agent thread running; device locks in a folder of the
session's own."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import pytest

# The vcan tier's fixtures (`vcan_channel`, `vcan_link`) for vcan tests in any folder.
pytest_plugins = ["tests.vcan.fixtures"]


@pytest.fixture(autouse=True, scope="session")
def device_lock_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The drivers' device locks (agent.lockfile) in this session's temporary folder, not the machine's
    /run/lock: CI may not own it, and a QEMU guest sees the host's over 9p, where flock is not real.
    Subprocesses (the CLI tests) inherit it."""
    saved = os.environ.get("OWMM_LOCK_DIR")
    os.environ["OWMM_LOCK_DIR"] = str(tmp_path_factory.mktemp("device-locks"))
    yield
    if saved is None:
        os.environ.pop("OWMM_LOCK_DIR", None)
    else:
        os.environ["OWMM_LOCK_DIR"] = saved


def _agent_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name.startswith("owmm")}


@pytest.fixture(autouse=True)
def no_leaked_threads() -> Iterator[None]:
    """Fail a test that leaves an `owmm-*` thread alive (the agent names all of its threads so)."""
    before = _agent_threads()
    yield
    deadline = time.monotonic() + 2.0
    leaked = _agent_threads() - before
    while leaked and time.monotonic() < deadline:
        time.sleep(0.01)
        leaked = {t for t in leaked if t.is_alive()}
    assert not leaked, f"test leaked threads: {sorted(t.name for t in leaked)}"
