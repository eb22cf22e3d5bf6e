"""The Ranger emulator as a separate process, for tests, benchmarks and the fixture recorder.

`python -m firmware_shims.ranger ... --control stdin`, driven over its JSON-lines control channel
(control.py). Its stdout is read on a helper thread, so every wait for a line is bounded: a hung
emulator fails with a message naming what it waited for, instead of blocking its caller.
"""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Self


class EmulatorProcessError(RuntimeError):
    """The emulator did not start, did not answer in time, exited, or refused a request."""


class EmulatorProcess:
    """A running emulator process and its control channel; `start` makes one, `close` ends it."""

    def __init__(self, process: subprocess.Popen[str], *, reply_timeout_s: float) -> None:
        self.process = process
        self.reply_timeout_s = reply_timeout_s
        self._lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read_lines, name="emu-ranger-stdout", daemon=True)
        self._reader.start()

    @classmethod
    def start(
        cls,
        args: Sequence[str],
        *,
        ready_timeout_s: float = 60.0,
        reply_timeout_s: float = 30.0,
        cwd: Path | None = None,
    ) -> Self:
        """Start `python -m firmware_shims.ranger --control stdin *args` and await its ready line, which
        it sends once it publishes on the bus. `EmulatorProcessError` (the process stopped) if it fails."""
        process = subprocess.Popen(
            [sys.executable, "-m", "firmware_shims.ranger", "--control", "stdin", *args],
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        emulator = cls(process, reply_timeout_s=reply_timeout_s)
        try:
            ready = json.loads(emulator._next_line(ready_timeout_s, "ready line"))
            if ready.get("ready") is not True:
                raise EmulatorProcessError(f"the Ranger emulator did not start: {ready}")
        except BaseException:
            emulator.close()
            raise
        return emulator

    def _read_lines(self) -> None:
        assert self.process.stdout is not None
        with contextlib.suppress(OSError, ValueError):  # the stream closed under us by `close`
            for line in self.process.stdout:
                self._lines.put(line)
        self._lines.put("")  # end of file: the process has exited

    def _next_line(self, timeout_s: float, what: str) -> str:
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            raise EmulatorProcessError(f"no {what} from the Ranger emulator within {timeout_s} s") from None
        if not line:
            raise EmulatorProcessError(
                f"the Ranger emulator exited with status {self.process.wait()} before its {what}"
            )
        return line

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        """One request on the control channel and its reply; `EmulatorProcessError` if it is refused."""
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        reply: dict[str, Any] = json.loads(self._next_line(self.reply_timeout_s, f"reply to {request}"))
        if not reply.get("ok"):
            raise EmulatorProcessError(f"the Ranger emulator refused {request}: {reply.get('error')}")
        return reply

    def set_fault(self, name: str, value: Any) -> None:
        self.call({"cmd": "fault", "name": name, "value": value})

    def snapshot(self) -> dict[str, Any]:
        """The emulator's ground truth: pose, speeds, odometers, modes and faults."""
        state: dict[str, Any] = self.call({"cmd": "state"})["state"]
        return state

    def reset(self) -> None:
        """Back to power-on: standby, pose and odometers zero, no fault."""
        self.call({"cmd": "reset"})

    def close(self) -> None:
        """Ask the emulator to quit; terminate, then kill, a process that does not."""
        if self.process.poll() is None:
            with contextlib.suppress(OSError, ValueError, EmulatorProcessError):
                self.call({"cmd": "quit"})
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(timeout=15.0)
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=15.0)
        self._reader.join(timeout=10.0)  # it ends at the exited process's end of file
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()


__all__ = ["EmulatorProcess", "EmulatorProcessError"]
