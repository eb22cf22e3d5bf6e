"""Fixtures: the mock xArm controller as a separate process on its own loopback address."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable, Iterator

import pytest

from firmware_shims.xarm.process import MockProcess, start_mock

__all__ = ["MockProcess", "spawn_mock", "wait_for"]

_counter = itertools.count()


def wait_for(predicate: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    """Poll `predicate` until it holds (True) or `timeout_s` passes (False): awaiting another process."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return bool(predicate())


def _free_ip() -> str:
    # A loopback address of our own per mock (the SDK fixes the ports), spread by pid so that
    # concurrent test runs on one machine do not collide.
    n = next(_counter)
    return f"127.{20 + os.getpid() % 200}.{(n // 250) % 250}.{2 + n % 250}"


def spawn_mock(extra: tuple[str, ...] = ()) -> MockProcess:
    error: RuntimeError | None = None
    for _ in range(5):  # another run may hold an address: try the next one
        try:
            return start_mock(_free_ip(), extra)
        except RuntimeError as err:
            error = err
    raise RuntimeError(f"the xArm mock did not start in 5 tries: {error}")


@pytest.fixture(scope="module")
def mock_module() -> Iterator[MockProcess]:
    mock = spawn_mock()
    yield mock
    mock.stop()


@pytest.fixture
def mock(mock_module: MockProcess) -> MockProcess:
    """The module's mock, reset to power-on (faults off, initial pose) before each test."""
    mock_module.control.call("reset")
    return mock_module
