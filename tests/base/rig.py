"""Test rig for driver-to-emulator tests: the emulator in-process (`RangerEmulator`) or as a separate
process (`firmware_shims.ranger.process.EmulatorProcess`), the same `EmulatorHandle`."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

from firmware_shims.ranger.emulator import RangerEmulator
from firmware_shims.ranger.process import EmulatorProcess


class EmulatorHandle(Protocol):
    def set_fault(self, name: str, value: Any) -> None: ...

    def snapshot(self) -> dict[str, Any]: ...

    def reset(self) -> None: ...


def wait_until(condition: Callable[[], bool], timeout: float, what: str, poll: float = 0.02) -> None:
    """Poll `condition` (emulator state lives in another process) until it holds or `timeout` passes."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


__all__ = ["EmulatorHandle", "EmulatorProcess", "RangerEmulator", "wait_until"]
