"""The firmware shims as separate processes for the end-to-end tier, each awaited until it answers.

The Ranger emulator runs on a kernel vcan0 (socketcan), driven over its JSON-lines control channel on
stdin/stdout; the xArm mock (the shim's own `start_mock`) binds a loopback address of its own (the SDK
fixes the ports, 502 needs root: CI and User-Mode Linux run as root) with its JSON-lines control port.
Every wait is bounded and generous: inside User-Mode Linux a Python start-up alone takes seconds.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import IO, Any, Protocol

import can

from firmware_shims.xarm.process import MockProcess, start_mock

START_TIMEOUT_S = 120.0  # a Python process importing numpy and python-can under UML
ANSWER_TIMEOUT_S = 30.0
CALL_TIMEOUT_S = 30.0
CLOSE_TIMEOUT_S = 60.0  # a robot closes in about 1 s even under UML; past this it is hung


class ShimError(RuntimeError):
    """A shim did not start or did not answer; the message says which and why."""


def wait_until(condition: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    """Poll `condition` (its state lives in another process) until it holds; AssertionError naming `what`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


class _Closeable(Protocol):
    def close(self) -> None: ...


def close_within(closeable: _Closeable, what: str, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
    """`closeable.close()`, failing with every thread's stack if it is still running after `timeout_s`.

    A hung close (a driver waiting on a vendor thread) then fails its own test quickly and says where,
    instead of eating the tier's time limit. The helper thread is a daemon: it cannot keep pytest alive.
    """
    errors: list[BaseException] = []

    def close() -> None:
        try:
            closeable.close()
        except BaseException as err:  # re-raised in the test's thread
            errors.append(err)

    closer = threading.Thread(target=close, name=f"e2e-close-{what}", daemon=True)
    closer.start()
    closer.join(timeout_s)
    if closer.is_alive():
        raise AssertionError(f"{what} did not close within {timeout_s} s; threads:\n{thread_stacks()}")
    if errors:
        raise errors[0]


def thread_stacks() -> str:
    """Every live thread's name and stack, for a failure message."""
    names = {t.ident: t.name for t in threading.enumerate()}
    return "\n".join(
        f"--- {names.get(ident, ident)}\n{''.join(traceback.format_stack(frame))}"
        for ident, frame in sys._current_frames().items()
    )


def _read_line(stream: IO[str], timeout_s: float, what: str) -> str:
    ready, _, _ = select.select([stream], [], [], timeout_s)
    if not ready:
        raise ShimError(f"{what}: no line within {timeout_s} s")
    line = stream.readline()
    if not line:
        raise ShimError(f"{what}: the process closed its output")
    return line


def _stop(process: subprocess.Popen[str]) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=15.0)


class RangerEmulatorProcess:
    """`python -m firmware_shims.ranger --interface socketcan --channel <vcan> --control stdin`."""

    def __init__(self, channel: str, extra_args: Sequence[str] = ()) -> None:
        self.channel = channel
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "firmware_shims.ranger",
                "--interface",
                "socketcan",
                "--channel",
                channel,
                "--control",
                "stdin",
                *extra_args,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        try:
            ready = json.loads(_read_line(self._stdout, START_TIMEOUT_S, "Ranger emulator ready line"))
            if ready.get("ready") is not True:
                raise ShimError(f"Ranger emulator not ready: {ready}")
            self.snapshot()  # the control channel answers
            self._await_feedback()  # and the emulator publishes on the bus
        except BaseException:
            self.close()
            raise

    @property
    def _stdout(self) -> IO[str]:
        assert self.process.stdout is not None
        return self.process.stdout

    def _await_feedback(self) -> None:
        """Block until a 0x211 system-state frame from the emulator arrives on the bus."""
        bus = can.Bus(
            interface="socketcan", channel=self.channel, can_filters=[{"can_id": 0x211, "can_mask": 0x7FF}]
        )
        try:
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            while time.monotonic() < deadline:
                msg = bus.recv(timeout=1.0)
                if msg is not None and msg.arbitration_id == 0x211:
                    return
        finally:
            bus.shutdown()
        raise ShimError(f"Ranger emulator: no 0x211 frame on {self.channel} within {ANSWER_TIMEOUT_S} s")

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        reply: dict[str, Any] = json.loads(_read_line(self._stdout, CALL_TIMEOUT_S, f"reply to {request}"))
        if not reply.get("ok"):
            raise ShimError(f"Ranger emulator refused {request}: {reply.get('error')}")
        return reply

    def snapshot(self) -> dict[str, Any]:
        state: dict[str, Any] = self.call({"cmd": "state"})["state"]
        return state

    def reset(self) -> None:
        self.call({"cmd": "reset"})

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(OSError, ValueError, ShimError):
                self.call({"cmd": "quit"})
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(timeout=15.0)
        _stop(self.process)
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                stream.close()


def _loopback_address(attempt: int) -> str:
    # An address of its own per run (pid-spread), so a mock of another test run never answers ours.
    return f"127.{30 + os.getpid() % 200}.{attempt % 250}.{2 + (os.getpid() // 200) % 250}"


def start_xarm_mock(attempts: int = 3) -> MockProcess:
    """The shim's own `start_mock` on a loopback address of this run; the next address if one is taken."""
    errors = []
    for attempt in range(attempts):
        try:
            return start_mock(
                _loopback_address(attempt), ready_timeout_s=START_TIMEOUT_S, control_timeout_s=CALL_TIMEOUT_S
            )
        except RuntimeError as err:
            errors.append(str(err))
    raise ShimError(f"the xArm mock did not start after {attempts} tries: {'; '.join(errors)}")
