"""Fixtures: the mock xArm controller as a separate process on its own loopback address."""

from __future__ import annotations

import itertools
import json
import os
import select
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from firmware_shims.xarm.server import ControlClient

_counter = itertools.count()


@dataclass
class MockProcess:
    ip: str
    control: ControlClient
    process: subprocess.Popen[str]

    def status(self) -> dict[str, object]:
        result: dict[str, object] = self.control.call("status")
        return result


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
    for _ in range(5):
        ip = _free_ip()
        proc = subprocess.Popen(
            [sys.executable, "-m", "firmware_shims.xarm", "--ip", ip, *extra],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 20.0)
        line = proc.stdout.readline() if ready else ""
        info = json.loads(line) if line.startswith("{") else {"ready": False, "error": "no ready line"}
        if info.get("ready"):
            return MockProcess(ip, ControlClient(ip), proc)
        proc.terminate()
        proc.wait(5)
    raise RuntimeError(f"the xArm mock did not start: {info}")


def stop_mock(mock: MockProcess) -> None:
    mock.control.close()
    mock.process.terminate()
    try:
        mock.process.wait(5)
    except subprocess.TimeoutExpired:
        mock.process.kill()
        mock.process.wait(5)


@pytest.fixture(scope="module")
def mock_module() -> Iterator[MockProcess]:
    mock = spawn_mock()
    yield mock
    stop_mock(mock)


@pytest.fixture
def mock(mock_module: MockProcess) -> MockProcess:
    """The module's mock, reset to power-on (faults off, initial pose) before each test."""
    mock_module.control.call("reset")
    return mock_module
