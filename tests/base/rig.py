"""Test rig for driver-to-emulator tests: the emulator in-process or as a separate process, same API."""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from firmware_shims.ranger.emulator import RangerEmulator


class EmulatorHandle(Protocol):
    def set_fault(self, name: str, value: Any) -> None: ...

    def snapshot(self) -> dict[str, Any]: ...

    def reset(self) -> None: ...


class ProcessEmulator:
    """`python -m firmware_shims.ranger ... --control stdin`, driven over its JSON-lines control channel.

    Its stdout is read on a helper thread, so every wait for a line is bounded: a hung emulator fails
    the test with a message instead of blocking it until pytest's own timeout.
    """

    def __init__(self, args: list[str], ready_timeout: float = 60.0, reply_timeout: float = 30.0) -> None:
        self.reply_timeout = reply_timeout
        self.process = subprocess.Popen(
            [sys.executable, "-m", "firmware_shims.ranger", "--control", "stdin", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self._lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read_lines, name="emu-ranger-stdout", daemon=True)
        self._reader.start()
        ready = json.loads(self._next_line(ready_timeout, "ready line"))  # sent once it publishes
        assert ready["ready"] is True

    def _read_lines(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line)
        self._lines.put("")  # end of file: the process has exited

    def _next_line(self, timeout: float, what: str) -> str:
        try:
            line = self._lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"no {what} from the emulator within {timeout} s") from None
        if not line:
            raise RuntimeError(f"emulator exited with status {self.process.wait()} before its {what}")
        return line

    def _call(self, request: dict[str, Any]) -> dict[str, Any]:
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        reply: dict[str, Any] = json.loads(self._next_line(self.reply_timeout, f"reply to {request}"))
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
            with contextlib.suppress(OSError, ValueError, RuntimeError, AssertionError):
                self._call({"cmd": "quit"})
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._reader.join(timeout=10.0)  # it ends at the exited process's end of file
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
