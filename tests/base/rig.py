"""Test rig for driver-to-emulator tests: the emulator in-process or as a separate process, same API."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any, Protocol

from firmware_shims.ranger.emulator import RangerEmulator


class EmulatorHandle(Protocol):
    def set_fault(self, name: str, value: Any) -> None: ...

    def snapshot(self) -> dict[str, Any]: ...

    def reset(self) -> None: ...


class ProcessEmulator:
    """`python -m firmware_shims.ranger ... --control stdin`, driven over its JSON-lines control channel."""

    def __init__(self, args: list[str], ready_timeout: float = 60.0) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "firmware_shims.ranger", "--control", "stdin", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()  # the ready line; blocks until the emulator publishes
        if not line:
            code = self.process.wait(timeout=ready_timeout)
            raise RuntimeError(f"emulator exited with status {code} before it was ready")
        ready = json.loads(line)
        assert ready["ready"] is True

    def _call(self, request: dict[str, Any]) -> dict[str, Any]:
        assert self.process.stdin is not None
        assert self.process.stdout is not None
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        reply: dict[str, Any] = json.loads(self.process.stdout.readline())
        if not reply.get("ok"):
            raise RuntimeError(f"emulator refused {request}: {reply.get('error')}")
        return reply

    def set_fault(self, name: str, value: Any) -> None:
        self._call({"cmd": "fault", "name": name, "value": value})

    def snapshot(self) -> dict[str, Any]:
        state: dict[str, Any] = self._call({"cmd": "state"})["state"]
        return state

    def reset(self) -> None:
        self._call({"cmd": "reset"})

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(OSError, ValueError, RuntimeError):
                self._call({"cmd": "quit"})
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()


def wait_until(condition: Callable[[], bool], timeout: float, what: str, poll: float = 0.02) -> None:
    """Poll `condition` (emulator state lives in another process) until it holds or `timeout` passes."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


__all__ = ["EmulatorHandle", "ProcessEmulator", "RangerEmulator", "wait_until"]
