"""The firmware shims as separate processes for the end-to-end tier, each awaited until it answers.

The Ranger emulator runs on a kernel vcan0 (socketcan), driven over its JSON-lines control channel on
stdin/stdout; the xArm mock (the shim's own `start_mock`) binds a loopback address of its own (the SDK
fixes the ports, 502 needs root: CI and User-Mode Linux run as root) with its JSON-lines control port.
Every wait is bounded and generous: inside User-Mode Linux a Python start-up alone takes seconds.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Protocol

import can

from firmware_shims.ranger.process import EmulatorProcess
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


class RangerEmulatorProcess(EmulatorProcess):
    """The emulator on a socketcan `channel`, started and awaited until it answers on its control channel
    and publishes on the bus (`python -m firmware_shims.ranger --interface socketcan --channel ...`)."""

    channel: str

    @classmethod
    def on_channel(cls, channel: str, extra_args: Sequence[str] = ()) -> RangerEmulatorProcess:
        emulator = cls.start(
            ["--interface", "socketcan", "--channel", channel, *extra_args],
            ready_timeout_s=START_TIMEOUT_S,
            reply_timeout_s=CALL_TIMEOUT_S,
        )
        emulator.channel = channel
        try:
            emulator.snapshot()  # the control channel answers
            emulator.await_feedback()  # and the emulator publishes on the bus
        except BaseException:
            emulator.close()
            raise
        return emulator

    def await_feedback(self) -> None:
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
