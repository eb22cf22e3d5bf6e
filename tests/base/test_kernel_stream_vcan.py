"""The 0x111 stream in the kernel (CAN_BCM) on a real vcan0: who sends it, and what stops it.

Each test reads what the bus carried (a sniffer with the kernel's stamps) and what the emulated base
did (its ground truth and watchdog), never how fast anything ran.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import can
import pytest

from agent.base import ranger_codec as rc
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.types import BodyTwist
from firmware_shims.ranger import wire
from tests.base.rig import EmulatorProcess, wait_until
from tests.vcan.fixtures import VCAN_CHANNEL

pytestmark = pytest.mark.vcan

TIMEOUT = 30.0  # s for any awaited event (returns as soon as it happens)
SILENCE = 0.6  # s without 0x111: longer than the base's own 500 ms command timeout


@pytest.fixture
def emulator(vcan_channel: str, vcan_emulator_process: EmulatorProcess) -> EmulatorProcess:
    vcan_emulator_process.reset()
    return vcan_emulator_process


@pytest.fixture
def sniffer(vcan_channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(
        interface="socketcan",
        channel=vcan_channel,
        can_filters=[{"can_id": rc.ID_MOTION_COMMAND, "can_mask": rc.MAX_STANDARD_ID, "extended": False}],
    )
    yield bus
    bus.shutdown()


def _config(**overrides: object) -> RangerConfig:
    return RangerConfig(
        interface="socketcan",
        channel=VCAN_CHANNEL,
        enable_timeout=20.0,
        mode_timeout=20.0,
        state_max_age=2.0,
        **overrides,  # type: ignore[arg-type]
    )


def _frames_until_silence(sniffer: can.BusABC) -> list[can.Message]:
    """Every 0x111 the sniffer holds or gets until none has come for SILENCE s.

    A recv that waited SILENCE s for nothing means the bus carried nothing then, however late this
    process ran: a frame that came meanwhile would be waiting in the socket.
    """
    frames: list[can.Message] = []
    while (msg := sniffer.recv(timeout=SILENCE)) is not None:
        frames.append(msg)
        assert len(frames) < 20_000, "the 0x111 stream never fell silent"
    return frames


def test_on_socketcan_the_kernel_sends_the_command_stream(
    emulator: EmulatorProcess,
    sniffer: can.BusABC,
) -> None:
    with RangerBase(_config()) as base:
        assert base.state().command_stream == "kernel"
        wait_until(  # refreshed each poll: a single command lapses after the 0.2 s hold time
            lambda: (base.set_twist(BodyTwist(0.2, 0.0, 0.0)), emulator.snapshot()["vx"] > 0.0)[1],
            TIMEOUT,
            "the base to move",
            poll=0.05,
        )
        base.set_twist(BodyTwist())
        # Once at the start; again each time a loaded machine kept the thread past the dead-man.
        assert base.state().stats.kernel_stream_restarts >= 1
    assert sniffer.recv(timeout=TIMEOUT) is not None


def test_a_stream_thread_that_stops_refreshing_lets_the_kernel_stop_and_the_base_with_it(
    emulator: EmulatorProcess,
    sniffer: can.BusABC,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The longest hold the config allows (1 s): the thread freezes within a stream period of the last
    # refresh, so only the frozen thread stops the stream, not the hold time.
    config = _config(hold_time=1.0)
    with RangerBase(config) as base:
        watchdog_before = emulator.snapshot()["stats"]["watchdog_expiries"]

        def moving() -> bool:
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            return bool(emulator.snapshot()["vx"] > 0.0)

        wait_until(moving, TIMEOUT, "the base to move", poll=0.05)
        restarts_before = base.state().stats.kernel_stream_restarts
        resume = threading.Event()
        refresh = base._tx_once
        monkeypatch.setattr(base, "_tx_once", resume.wait)  # a hung agent: no refresh at all
        try:
            frames = _frames_until_silence(sniffer)
            assert frames, "no 0x111 on the bus at all"
            # Nothing zeroed the command: the kernel went on sending the moving one without the
            # thread, then fell silent by itself, and the base's own timeout stopped it.
            assert wire.read_motion_command(frames[-1].data).linear > 0.0
            wait_until(lambda: emulator.snapshot()["vx"] == 0.0, TIMEOUT, "the base to stop", poll=0.05)
            assert emulator.snapshot()["stats"]["watchdog_expiries"] > watchdog_before
        finally:
            monkeypatch.setattr(base, "_tx_once", refresh)
            resume.set()
        wait_until(moving, TIMEOUT, "the base to move again once the thread refreshes", poll=0.05)
        base.set_twist(BodyTwist())
        # The stream had run out and was started again.
        assert base.state().stats.kernel_stream_restarts > restarts_before


def test_closing_the_driver_ends_the_kernel_stream_on_a_zero_command(
    emulator: EmulatorProcess,
    sniffer: can.BusABC,
) -> None:
    with RangerBase(_config()) as base:
        wait_until(
            lambda: (base.set_twist(BodyTwist(0.2, 0.0, 0.0)), emulator.snapshot()["vx"] > 0.0)[1],
            TIMEOUT,
            "the base to move",
            poll=0.05,
        )
    frames = _frames_until_silence(sniffer)
    assert frames, "no 0x111 on the bus at all"
    assert wire.read_motion_command(frames[-1].data) == wire.HostMotion(0.0, 0.0, 0.0, 0.0)


def test_the_thread_stream_remains_a_choice_on_socketcan(
    emulator: EmulatorProcess,
    sniffer: can.BusABC,
) -> None:
    with RangerBase(_config(command_stream="thread")) as base:
        assert base.state().command_stream == "thread"
        wait_until(
            lambda: (base.set_twist(BodyTwist(0.2, 0.0, 0.0)), emulator.snapshot()["vx"] > 0.0)[1],
            TIMEOUT,
            "the base to move",
            poll=0.05,
        )
        base.set_twist(BodyTwist())
        assert base.state().stats.kernel_stream_restarts == 0
