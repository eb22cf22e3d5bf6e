"""Suite-wide fixtures: every test must leave no agent thread running."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

# The vcan tier's fixtures (`vcan_channel`, `vcan_link`) for vcan tests in any folder.
pytest_plugins = ["tests.vcan.fixtures"]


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
