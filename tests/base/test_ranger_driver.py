"""Driver behaviour against the in-process emulator on the virtual bus: send path, refusals, bad frames."""

from __future__ import annotations

import dataclasses
import errno
import itertools
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

import can
import pytest
from can.interfaces.virtual import VirtualBus

from agent.base import ranger_codec as rc
from agent.base.interface import BaseLimits
from agent.base.ranger_driver import (
    RECEIVED_IDS,
    LinkState,
    RangerBase,
    RangerCommandError,
    RangerConfig,
    RangerEnableError,
    RangerState,
    _prepare_read_socket,
    receive_filters,
)
from agent.clock import ManualClock
from agent.config import from_mapping
from agent.errors import ConfigError, SafetyTripError, StaleDataError
from agent.safety import SafetyEvent, SafetyMonitor
from agent.types import BodyTwist
from firmware_shims.ranger import wire
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from tests.base.rig import wait_until

pytestmark = pytest.mark.unit

TIMEOUT = 30.0  # s for an awaited event: generous for a loaded machine, returns as soon as it happens
_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"ranger-driver-{next(_channels)}"


@pytest.fixture
def emulator(channel: str) -> Iterator[RangerEmulator]:
    with RangerEmulator(
        lambda: can.Bus(interface="virtual", channel=channel), config=EmulatorConfig()
    ) as emu:
        yield emu


@pytest.fixture
def config(channel: str) -> RangerConfig:
    # state_max_age 2 s: a loaded machine can stall the receive thread past the 0.5 s default, which
    # would refuse motion as stale in tests about something else (the silent-base test checks staleness).
    return RangerConfig(
        interface="virtual", channel=channel, limits=BaseLimits(max_linear_speed=0.5), state_max_age=2.0
    )


class Sniffer:
    """A second node on the virtual bus; its queue fills synchronously with every frame sent."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def motion_frames(self) -> list[can.Message]:
        """Every 0x111 received so far (drains the queue)."""
        frames = []
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == rc.ID_MOTION_COMMAND:
                frames.append(msg)
        return frames

    def close(self) -> None:
        self.bus.shutdown()


def await_state(base: RangerBase, predicate: Callable[[RangerState], bool], what: str) -> None:
    """`base.wait_for` bounded in wall time: on a `ManualClock` the driver's own deadline never comes."""
    wait_until(lambda: predicate(base.state()), TIMEOUT, what)


def _i16x4(data: bytes) -> list[int]:
    return [int.from_bytes(data[i : i + 2], "big", signed=True) for i in range(0, 8, 2)]


@pytest.fixture
def sniffer(channel: str) -> Iterator[Sniffer]:
    s = Sniffer(channel)
    yield s
    s.close()


def test_set_twist_returns_the_first_ramp_step_not_the_request(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    with RangerBase(config) as base:
        sent = base.set_twist(BodyTwist(2.0, 0.0, 0.0))
    step = config.limits.max_linear_accel / config.stream_rate
    assert sent.vx == pytest.approx(step)


def test_stream_ramps_up_to_the_speed_limit(emulator: RangerEmulator, config: RangerConfig) -> None:
    with RangerBase(config) as base:

        def at_limit() -> bool:
            base.set_twist(BodyTwist(2.0, 0.0, 0.0))
            return base.state().sent_twist.vx >= config.limits.max_linear_speed - 1e-9

        wait_until(at_limit, TIMEOUT, "the ramp to reach the limit")
        assert base.state().sent_twist.vx == pytest.approx(config.limits.max_linear_speed)


def test_hold_time_is_measured_on_the_injected_clock(emulator: RangerEmulator, config: RangerConfig) -> None:
    clock = ManualClock(start_ns=10**12)
    with RangerBase(config, clock=clock) as base:
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        wait_until(lambda: base.state().sent_twist.vx > 0.0, TIMEOUT, "a non-zero frame")
        clock.advance(config.hold_time + 0.001)
        await_state(base, lambda s: s.stats.hold_expiries == 1, "the hold to expire")
        wait_until(lambda: base.state().sent_twist == BodyTwist(), TIMEOUT, "zeros in the stream")


def test_stop_on_a_safety_trip_refuses_motion(emulator: RangerEmulator, config: RangerConfig) -> None:
    safety = SafetyMonitor([5.0])
    with RangerBase(config, safety=safety) as base:
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        safety.trip(SafetyEvent(0, "test trip"))
        with pytest.raises(SafetyTripError):
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        wait_until(lambda: base.state().sent_twist == BodyTwist(), TIMEOUT, "zeros after the trip")


class _TripBetweenCheckAndSend(SafetyMonitor):
    """Answers its first `tripped` read with "clear", but only after another thread (the arm's report
    thread, in life) has tripped it and run the stop hooks: a trip landing inside `set_twist`."""

    def __init__(self) -> None:
        super().__init__([5.0])
        self.reads = 0

    @property
    def tripped(self) -> bool:
        self.reads += 1
        if self.reads > 1:
            return super().tripped
        reporter = threading.Thread(target=self.trip, args=(SafetyEvent(0, "trip inside set_twist"),))
        reporter.start()
        reporter.join(TIMEOUT)
        return False


def test_a_trip_between_the_check_and_the_send_keeps_the_stop(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    safety = _TripBetweenCheckAndSend()
    with RangerBase(config, safety=safety) as base:
        with pytest.raises(SafetyTripError):
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        assert safety.reads >= 2  # the driver looked again under its lock
        wait_until(lambda: base.state().sent_twist == BodyTwist(), TIMEOUT, "zeros after the trip")
        time.sleep(0.1)  # a stored non-zero target would be back in the stream by now (50 Hz)
        assert base.state().sent_twist == BodyTwist()


def test_the_motion_mode_changes_only_once_the_base_reports_standstill(
    emulator: RangerEmulator, config: RangerConfig, sniffer: Sniffer
) -> None:
    with RangerBase(config) as base:

        def rolling() -> bool:
            base.set_twist(BodyTwist(0.4, 0.0, 0.0))
            return bool(emulator.snapshot()["vx"] > 0.3)

        wait_until(rolling, TIMEOUT, "the base to roll forward")

        def in_crab_mode() -> bool:
            base.set_twist(BodyTwist(0.0, 0.1, 0.0))  # crab: the wheels must turn 90 degrees
            mode = base.state().motion_mode
            return mode is not None and mode.value.mode is rc.MotionMode.PARALLEL

        wait_until(in_crab_mode, TIMEOUT, "the switch to crab mode")
    frames = []
    while (msg := sniffer.bus.recv(timeout=0.0)) is not None:
        frames.append(msg)
    switch = next(
        i
        for i, f in enumerate(frames)
        if f.arbitration_id == rc.ID_MOTION_MODE_COMMAND and f.data[0] == rc.MotionMode.PARALLEL.value
    )
    reported = [rc.decode_frame(f.arbitration_id, f.data) for f in frames[:switch]]
    speeds = [m for m in reported if isinstance(m, rc.MotionState)]
    assert max(m.linear for m in speeds) > 0.3  # it did roll before
    assert abs(speeds[-1].linear) < config.standstill_speed  # and stood still when the wheels turned


def test_an_unexpected_error_in_the_command_stream_is_counted_and_the_stream_goes_on(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    base = RangerBase(config)
    real_tx_once = base._tx_once
    failures = iter([RuntimeError("a bug in one period")])

    def tx_once_failing_once() -> None:
        error = next(failures, None)
        if error is not None:
            raise error
        real_tx_once()

    base._tx_once = tx_once_failing_once  # type: ignore[method-assign]
    with base:
        wait_until(lambda: base.state().stats.thread_errors == 1, TIMEOUT, "the error to be counted")

        def moving() -> bool:
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            return base.state().sent_twist.vx > 0.0

        wait_until(moving, TIMEOUT, "the stream to carry a command after the error")


def test_close_sends_a_final_zero_command(
    emulator: RangerEmulator, config: RangerConfig, sniffer: Sniffer
) -> None:
    # On a ManualClock the hold never expires, so the stream is still non-zero when close() begins.
    with RangerBase(config, clock=ManualClock(start_ns=10**12)) as base:
        wait_until(lambda: base.state().sent_twist == BodyTwist(), TIMEOUT, "the stream")
        base.set_twist(BodyTwist(0.3, 0.0, 0.0))
        wait_until(lambda: base.state().sent_twist.vx > 0.0, TIMEOUT, "a non-zero frame")
    frames = sniffer.motion_frames()
    assert any(_i16x4(f.data)[0] > 0 for f in frames)
    assert _i16x4(frames[-1].data) == [0, 0, 0, 0]


def test_corrupted_frames_are_counted_and_dropped(emulator: RangerEmulator, config: RangerConfig) -> None:
    emulator.set_fault("corrupt_probability", 0.3)
    with RangerBase(config) as base:
        decoded = base.wait_for(lambda s: s.stats.codec_errors >= 20, TIMEOUT, "corrupted frames").stats
        base.wait_for(
            lambda s: s.stats.frames_decoded > decoded.frames_decoded + 20, TIMEOUT, "good frames after them"
        )
        assert base.system_state().value.control_mode is rc.ControlMode.CAN


def test_dropped_frames_do_not_stop_the_driver(emulator: RangerEmulator, config: RangerConfig) -> None:
    emulator.set_fault("drop_probability", 0.5)
    with RangerBase(config) as base:
        wait_until(lambda: emulator.stats.frames_dropped > 50, TIMEOUT, "dropped frames")
        assert base.set_twist(BodyTwist(0.2, 0.0, 0.0)).vx > 0.0


def test_silent_base_refuses_motion_as_stale(emulator: RangerEmulator, config: RangerConfig) -> None:
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)

        def refused_as_stale() -> bool:
            try:
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            except StaleDataError as err:
                return "0x211" in str(err)
            return False

        wait_until(refused_as_stale, TIMEOUT, "a stale-state refusal")


def _await_stale_system(base: RangerBase, max_age_s: float) -> None:
    def stale() -> bool:
        system = base.state().system
        return system is not None and (base.clock.now_ns() - system.stamp_ns) * 1e-9 > max_age_s

    wait_until(stale, TIMEOUT, "a 0x211 older than state_max_age")


T = TypeVar("T")


def _once_the_call_waits_the_base_speaks(
    base: RangerBase, emulator: RangerEmulator, call: Callable[[], T]
) -> T:
    """Run `call` on a silent base, which speaks again once the call waits in its grace."""

    def speak_once_waited_on() -> None:
        # Condition._waiters: the call is blocked in its grace (CPython's own bookkeeping)
        wait_until(lambda: len(base._changed._waiters) > 0, TIMEOUT, "the call waiting")  # type: ignore[attr-defined]
        emulator.set_fault("silent", False)

    speaker = threading.Thread(target=speak_once_waited_on)
    speaker.start()
    try:
        return call()
    finally:
        speaker.join(TIMEOUT)


def test_a_stale_state_is_waited_on_until_the_receive_thread_reads_a_newer_one(
    emulator: RangerEmulator, channel: str
) -> None:
    # As after a stall of the whole process: the command comes before the receive thread has read
    # the frames that arrived meanwhile. Here the base goes silent, then speaks again once the command
    # is waiting.
    config = RangerConfig(interface="virtual", channel=channel, state_max_age=0.5, stale_state_grace=2.0)
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)
        _await_stale_system(base, config.state_max_age)
        sent = _once_the_call_waits_the_base_speaks(
            base, emulator, lambda: base.set_twist(BodyTwist(0.1, 0.0, 0.0))
        )
        assert sent.vx > 0.0
        assert base.state().stats.stale_state_waits == 1


def test_a_stall_inside_the_grace_does_not_use_it_up(emulator: RangerEmulator, channel: str) -> None:
    # The whole process stalls (the guest of a loaded machine: 6-13 s seen) while the command waits:
    # the first wait slice returns late, holding the lock, so nothing was read meanwhile. The grace
    # counts that slice at its own length and waits on for the frames that came in.
    config = RangerConfig(interface="virtual", channel=channel, state_max_age=0.5, stale_state_grace=0.3)
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)
        _await_stale_system(base, config.state_max_age)
        condition = base._changed
        plain_wait = condition.wait
        stalls: list[float] = []

        def wait_then_stall(timeout: float | None = None) -> bool:
            woke = plain_wait(timeout)
            if not stalls:
                stalls.append(1.0)
                time.sleep(stalls[0])  # with the lock held, as a stopped process holds it
            return woke

        condition.wait = wait_then_stall  # type: ignore[method-assign]
        try:
            sent = _once_the_call_waits_the_base_speaks(
                base, emulator, lambda: base.set_twist(BodyTwist(0.1, 0.0, 0.0))
            )
        finally:
            condition.wait = plain_wait  # type: ignore[method-assign]
        assert stalls == [1.0]
        assert sent.vx > 0.0
        assert base.state().stats.stale_state_waits == 1


def test_a_stale_wheel_odometry_is_waited_on_until_a_newer_0x221_is_read(
    emulator: RangerEmulator, channel: str
) -> None:
    config = RangerConfig(interface="virtual", channel=channel, state_max_age=0.5, stale_state_grace=2.0)
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)
        _await_stale_system(base, 2 * config.state_max_age)  # the 0x221 stale too (see below)
        before = base.wheel_odometry()  # the newest 0x221 before the silence
        odom = _once_the_call_waits_the_base_speaks(
            base, emulator, lambda: base.wheel_odometry(max_age_s=0.5)
        )
        assert odom.stamp_ns > before.stamp_ns  # a frame the base sent after it spoke again


def test_a_wheel_odometry_silent_through_the_grace_is_stale(emulator: RangerEmulator, channel: str) -> None:
    config = RangerConfig(interface="virtual", channel=channel, state_max_age=0.5, stale_state_grace=0.3)
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)
        # Twice the age: the last 0x221 may have gone out a tick after the last 0x211, so at exactly
        # state_max_age it can still be fresh (a fresh clone's host tier, beside other work, failed so).
        _await_stale_system(base, 2 * config.state_max_age)
        with pytest.raises(StaleDataError, match="0x221 motion state is"):
            base.wheel_odometry(max_age_s=0.5)
        base.wheel_odometry()  # without an age, the newest is what there is


def test_a_base_silent_through_the_grace_is_refused_saying_so(emulator: RangerEmulator, channel: str) -> None:
    config = RangerConfig(interface="virtual", channel=channel, state_max_age=0.5, stale_state_grace=0.3)
    with RangerBase(config) as base:
        emulator.set_fault("silent", True)
        _await_stale_system(base, config.state_max_age)
        with pytest.raises(
            StaleDataError, match=r"0x211 .*waited 0\.3 s for a newer one, in which 0 frames were decoded"
        ):
            base.set_twist(BodyTwist(0.1, 0.0, 0.0))
        assert base.state().stats.stale_state_waits == 0


def test_open_against_a_silent_bus_says_no_system_state(channel: str) -> None:
    with pytest.raises(RangerEnableError, match="no 0x211"):
        RangerBase(RangerConfig(interface="virtual", channel=channel, enable_timeout=0.3)).open()


def test_unknown_and_extended_frames_are_counted_when_unfiltered(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    other = can.Bus(interface="virtual", channel=config.channel)
    try:
        with RangerBase(dataclasses.replace(config, receive_filter=False)) as base:
            other.send(can.Message(arbitration_id=0x321, data=bytes(8), is_extended_id=False))
            other.send(can.Message(arbitration_id=0x18FF0001, data=bytes(8), is_extended_id=True))
            base.wait_for(
                lambda s: s.stats.unknown_ids >= 1 and s.stats.codec_errors >= 1, TIMEOUT, "both frames"
            )
    finally:
        other.shutdown()


def test_both_version_queries_are_answered(emulator: RangerEmulator, config: RangerConfig) -> None:
    with RangerBase(config) as base:
        assert "emulator" in base.query_version(timeout=TIMEOUT)


def test_low_battery_warning_does_not_refuse_motion(emulator: RangerEmulator, config: RangerConfig) -> None:
    emulator.set_fault("low_battery", True)
    with RangerBase(config) as base:
        base.wait_for(
            lambda s: s.system is not None and s.system.value.error_code & rc.ErrorFlags.BATTERY_WARNING,
            TIMEOUT,
            "the warning bit",
        )
        assert base.set_twist(BodyTwist(0.2, 0.0, 0.0)).vx > 0.0


def test_config_loads_from_a_mapping_with_nested_limits() -> None:
    config = from_mapping(RangerConfig, {"channel": "can1", "limits": {"max_linear_speed": 0.3}})
    assert config.limits.max_linear_speed == 0.3


def test_config_rejects_a_non_positive_hold_time() -> None:
    with pytest.raises(ConfigError, match="hold_time"):
        from_mapping(RangerConfig, {"hold_time": 0.0})


def test_config_rejects_an_unknown_spin_field() -> None:
    with pytest.raises(ConfigError, match="spin_speed_field"):
        from_mapping(RangerConfig, {"spin_speed_field": "sideways"})


class FlakyBus(VirtualBus):  # type: ignore[misc]
    """A virtual bus whose sends fail with a given errno while `failures` > 0."""

    failures = 0
    error_code = errno.ENOBUFS

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if FlakyBus.failures > 0:
            FlakyBus.failures -= 1
            raise can.CanOperationError("Failed to transmit: injected", FlakyBus.error_code)
        super().send(msg, timeout)


@pytest.fixture
def flaky(channel: str) -> Iterator[type[FlakyBus]]:
    FlakyBus.failures, FlakyBus.error_code = 0, errno.ENOBUFS
    yield FlakyBus
    FlakyBus.failures = 0


def test_enobufs_is_retried_within_the_bound(
    emulator: RangerEmulator, config: RangerConfig, flaky: type[FlakyBus]
) -> None:
    with RangerBase(config, bus_factory=lambda: flaky(channel=config.channel)) as base:
        flaky.failures = config.send_retries  # every try of one frame but the last fails
        base.wait_for(lambda s: s.stats.send_retries >= config.send_retries, TIMEOUT, "the retries")
        sent = base.state().stats.frames_sent
        base.wait_for(lambda s: s.stats.frames_sent > sent, TIMEOUT, "the stream to go on")
        assert base.state().stats.send_failures == 0


def test_network_down_on_send_reopens_the_bus(
    emulator: RangerEmulator, config: RangerConfig, flaky: type[FlakyBus]
) -> None:
    with RangerBase(config, bus_factory=lambda: flaky(channel=config.channel)) as base:
        flaky.error_code = errno.ENETDOWN
        flaky.failures = 1
        base.wait_for(lambda s: s.stats.reconnects >= 1, TIMEOUT, "a reconnect")
        base.wait_for(lambda s: s.link is LinkState.UP, TIMEOUT, "the link to come back")
        assert base.state().stats.bus_failures == 1


class PendingErrorBus(VirtualBus):
    """A virtual bus that goes down as a SocketCAN socket does, its one pending error taken by a send.

    At link down the kernel leaves one ENETDOWN pending on each bound socket: select() reports it as
    readable, and the next recvmsg() or send takes it (sendmsg clears it too). python-can's SocketcanBus
    receives with select() on its `socket`, then recvmsg(). Here `socket` is one end of a socketpair and
    one queued byte is the pending error; the send waits until the receive thread's select has seen it,
    which is the order that left the driver's receive thread blocked in recvmsg on vcan0.
    """

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.socket, self._peer = socket.socketpair()
        self._down = threading.Event()
        self._selected = threading.Event()
        self._taken = threading.Event()

    def go_down(self) -> None:
        self._peer.send(b"E")
        self._down.set()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._down.is_set():
            return super()._recv_internal(timeout)
        ready, _, _ = select.select([self.socket], [], [], timeout)
        if not ready:
            return None, False
        self._selected.set()
        self._taken.wait(TIMEOUT)
        try:
            self.socket.recv(1)  # recvmsg: nothing is left, so a blocking socket waits for a frame
        except OSError as err:
            raise can.CanOperationError(f"Error receiving: {err.strerror}", err.errno) from err
        raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._down.is_set():
            super().send(msg, timeout)
            return
        if self._selected.wait(TIMEOUT) and not self._taken.is_set():
            self.socket.recv(1, socket.MSG_DONTWAIT)  # sendmsg takes the pending error (sock_error)
            self._taken.set()
        raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)

    def shutdown(self) -> None:
        self._peer.close()  # a read still blocked on `socket` ends with end of file
        self.socket.close()
        super().shutdown()


def test_link_down_is_seen_when_a_send_takes_the_pending_error_after_the_receive_select(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    buses: list[PendingErrorBus] = []

    def factory() -> can.BusABC:
        buses.append(PendingErrorBus(config.channel))
        return buses[-1]

    with RangerBase(config, bus_factory=factory) as base:
        buses[0].go_down()
        state = base.wait_for(lambda s: s.link is not LinkState.UP, TIMEOUT, "the driver to see the bus down")
    assert state.link_error is not None
    assert state.link_error.startswith("send failed")


class KernelFilteringBus(VirtualBus):  # type: ignore[misc]
    """A virtual bus whose receive filter passes error frames, as SocketCAN's separate error mask does."""

    def _matches_filters(self, msg: can.Message) -> bool:
        return bool(msg.is_error_frame) or bool(super()._matches_filters(msg))


def test_bus_off_error_frame_reopens_the_bus(emulator: RangerEmulator, config: RangerConfig) -> None:
    other = can.Bus(interface="virtual", channel=config.channel)

    def kernel_like() -> can.BusABC:
        return KernelFilteringBus(channel=config.channel, can_filters=receive_filters(config))

    try:
        with RangerBase(config, bus_factory=kernel_like) as base:
            other.send(can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8)))
            base.wait_for(lambda s: s.stats.reconnects >= 1, TIMEOUT, "a reconnect")
            base.wait_for(lambda s: s.link is LinkState.UP, TIMEOUT, "the link to come back")
            assert base.state().stats.error_frames == 1
    finally:
        other.shutdown()


def test_command_given_before_an_estop_does_not_resume_after_it(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    with RangerBase(config, clock=ManualClock(start_ns=10**12)) as base:  # the hold never expires here
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        wait_until(lambda: base.state().sent_twist.vx > 0.0, TIMEOUT, "motion")
        emulator.set_fault("estop", True)
        await_state(
            base,
            lambda s: s.system is not None and s.system.value.vehicle_state is rc.VehicleState.ESTOP,
            "the e-stop",
        )
        emulator.set_fault("estop", False)
        await_state(
            base,
            lambda s: s.system is not None and s.system.value.vehicle_state is rc.VehicleState.NORMAL,
            "the release",
        )
        released_at = emulator.stats.motion_commands
        wait_until(lambda: emulator.stats.motion_commands > released_at + 10, TIMEOUT, "stream frames")
        assert base.state().sent_twist == BodyTwist()
        assert emulator.snapshot()["vx"] == 0.0


@pytest.mark.parametrize(
    "twist",
    [BodyTwist(math.nan, 0.0, 0.0), BodyTwist(0.0, 0.0, math.nan), BodyTwist(math.inf, 0.0, 0.0)],
    ids=["nan-vx", "nan-wz", "inf-vx"],
)
def test_non_finite_twist_is_refused_and_stops_the_stream(
    emulator: RangerEmulator, config: RangerConfig, twist: BodyTwist
) -> None:
    # A NaN compares False with every limit: unchecked, vx ramps without bound and wz becomes the limit.
    with RangerBase(config, clock=ManualClock(start_ns=10**12)) as base:  # the hold never expires here
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        wait_until(lambda: base.state().sent_twist.vx > 0.0, TIMEOUT, "motion")
        with pytest.raises(RangerCommandError, match="not finite"):
            base.set_twist(twist)
        sent = base.state().stats.frames_sent
        await_state(base, lambda s: s.stats.frames_sent > sent + 5, "more stream frames")
        assert base.state().sent_twist == BodyTwist()


def test_a_curve_at_speed_ramps_the_yaw_rate_under_the_angular_acceleration_limit(
    emulator: RangerEmulator, config: RangerConfig
) -> None:
    # In Ackermann mode the yaw rate is set by the steering angle, which alone would step in a frame.
    with RangerBase(config, clock=ManualClock(start_ns=10**12)) as base:  # the hold never expires here

        def at_speed() -> bool:
            return base.set_twist(BodyTwist(0.3, 0.0, 0.0)).vx == pytest.approx(0.3)

        wait_until(at_speed, TIMEOUT, "straight at 0.3 m/s")
        sent = base.set_twist(BodyTwist(0.3, 0.0, 0.6))  # R = 0.5 m: Ackermann, not spin
    step = config.limits.max_angular_accel / config.stream_rate
    assert sent.vx == pytest.approx(0.3)
    assert sent.wz == pytest.approx(step)


# --- frame stamps: the interface's receive time, so a socket backlog ages a frame -------------------


class StampedSender:
    """A node on the virtual bus whose frames keep the timestamp given (as a kernel's receive stamp)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def system_state(self, *, age_s: float, battery_v: float) -> None:
        """A 0x211 (normal, CAN control) stamped `age_s` before now; `battery_v` tells it apart."""
        data = wire.system_state(0, 1, battery_v, 0, 0)
        msg = can.Message(
            arbitration_id=rc.ID_SYSTEM_STATE, data=data, is_extended_id=False, timestamp=time.time() - age_s
        )
        self.bus.send(msg)

    def close(self) -> None:
        self.bus.shutdown()


@pytest.fixture
def stamped_sender(channel: str) -> Iterator[StampedSender]:
    s = StampedSender(channel)
    yield s
    s.close()


def _listener(channel: str, **options: object) -> RangerConfig:
    return RangerConfig(interface="virtual", channel=channel, take_control=False, **options)  # type: ignore[arg-type]


def _await_battery(base: RangerBase, battery_v: float) -> rc.SystemState:
    await_state(
        base,
        lambda s: s.system is not None and s.system.value.battery_voltage == pytest.approx(battery_v),
        f"the 0x211 with {battery_v} V",
    )
    return base.system_state().value


def test_a_frame_that_waited_in_the_socket_is_stamped_with_its_bus_time(
    channel: str, stamped_sender: StampedSender
) -> None:
    clock = ManualClock(start_ns=10**12)  # does not move: every age seen is the frame's wait
    with RangerBase(_listener(channel), clock=clock) as base:
        stamped_sender.system_state(age_s=3.0, battery_v=24.1)
        _await_battery(base, 24.1)
        age_s = (clock.now_ns() - base.system_state().stamp_ns) * 1e-9
    assert 3.0 <= age_s < 3.0 + TIMEOUT


def test_a_backlogged_system_state_is_stale_however_recently_it_was_read(
    channel: str, stamped_sender: StampedSender
) -> None:
    config = _listener(channel, state_max_age=0.5)
    with RangerBase(config) as base:
        stamped_sender.system_state(age_s=1.0, battery_v=24.2)
        _await_battery(base, 24.2)
        with pytest.raises(StaleDataError, match="0x211"):
            base.system_state(max_age_s=config.state_max_age)


def test_receive_stamp_time_ignores_the_bus_stamp(channel: str, stamped_sender: StampedSender) -> None:
    clock = ManualClock(start_ns=10**12)
    with RangerBase(_listener(channel, stamp_time="receive"), clock=clock) as base:
        stamped_sender.system_state(age_s=3.0, battery_v=24.3)
        _await_battery(base, 24.3)
        assert base.system_state().stamp_ns == clock.now_ns()


def test_a_bus_stamp_in_the_future_is_counted_and_stamped_with_the_read_time(
    channel: str, stamped_sender: StampedSender
) -> None:
    clock = ManualClock(start_ns=10**12)
    with RangerBase(_listener(channel), clock=clock) as base:
        stamped_sender.system_state(age_s=-60.0, battery_v=24.4)
        _await_battery(base, 24.4)
        assert base.system_state().stamp_ns == clock.now_ns()
        assert base.state().stats.future_stamps == 1


def test_an_absurdly_old_bus_stamp_is_counted_and_only_looks_stale(
    channel: str, stamped_sender: StampedSender
) -> None:
    with RangerBase(_listener(channel)) as base:
        stamped_sender.system_state(age_s=3600.0, battery_v=24.5)
        _await_battery(base, 24.5)
        assert base.state().stats.old_stamps == 1
        with pytest.raises(StaleDataError, match="0x211"):
            base.system_state(max_age_s=base.config.max_bus_stamp_age)


def test_config_rejects_a_bus_stamp_bound_below_the_state_age() -> None:
    with pytest.raises(ConfigError, match="max_bus_stamp_age"):
        from_mapping(RangerConfig, {"state_max_age": 2.0, "max_bus_stamp_age": 1.0})


# --- receive filter: only the feedback IDs the driver acts on ---------------------------------------


def test_a_driver_in_control_filters_to_exactly_the_ids_it_acts_on(channel: str) -> None:
    filters = receive_filters(RangerConfig(interface="virtual", channel=channel))
    assert filters is not None
    assert {f["can_id"] for f in filters} == RECEIVED_IDS
    assert all(f["can_mask"] == 0x7FF and f.get("extended") is False for f in filters)


def test_every_received_id_is_decoded_and_none_is_per_actuator() -> None:
    assert RECEIVED_IDS <= rc.DECODED_IDS
    assert not RECEIVED_IDS & rc.ACTUATOR_IDS


def test_a_listen_only_driver_receives_every_id_by_default(channel: str) -> None:
    assert receive_filters(_listener(channel)) is None


def test_an_explicit_receive_filter_overrides_the_listen_only_default(channel: str) -> None:
    assert receive_filters(_listener(channel, receive_filter=True)) is not None


def _record_decoded_ids(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The IDs of every frame the codec decodes from now on, in order."""
    decoded: list[int] = []
    decode = rc.decode_frame

    def recording(can_id: int, data: bytes | bytearray, **flags: bool) -> rc.Feedback:
        decoded.append(can_id)
        return decode(can_id, data, **flags)

    monkeypatch.setattr(rc, "decode_frame", recording)
    return decoded


def test_filtered_ids_sent_on_the_virtual_bus_never_reach_the_decoder(
    channel: str, stamped_sender: StampedSender, monkeypatch: pytest.MonkeyPatch
) -> None:
    decoded = _record_decoded_ids(monkeypatch)
    with RangerBase(_listener(channel, receive_filter=True)) as base:
        for can_id, extended in ((0x251, False), (0x281, False), (0x321, False), (0x18FF0211, True)):
            stamped_sender.bus.send(
                can.Message(arbitration_id=can_id, data=bytes(8), is_extended_id=extended)
            )
        stamped_sender.system_state(age_s=0.0, battery_v=24.6)  # after them in the bus order
        _await_battery(base, 24.6)
        stats = base.state().stats
    assert decoded == [rc.ID_SYSTEM_STATE]
    assert (stats.frames_received, stats.unknown_ids, stats.codec_errors) == (1, 0, 0)


def test_frames_that_slip_past_the_filter_are_counted_and_never_decoded(
    channel: str, stamped_sender: StampedSender, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SocketCAN sets a socket's filter after binding it, so the first frames can slip past it: a bus
    that applies no filter at all stands in for that window here."""
    decoded = _record_decoded_ids(monkeypatch)
    unfiltered = lambda: can.Bus(interface="virtual", channel=channel)  # noqa: E731 - the bus it makes
    with RangerBase(_listener(channel, receive_filter=True), bus_factory=unfiltered) as base:
        for can_id, extended in ((0x251, False), (0x231, False), (0x211, True)):
            stamped_sender.bus.send(
                can.Message(arbitration_id=can_id, data=bytes(8), is_extended_id=extended)
            )
        stamped_sender.system_state(age_s=0.0, battery_v=24.7)  # after them in the bus order
        _await_battery(base, 24.7)
        stats = base.state().stats
    assert decoded == [rc.ID_SYSTEM_STATE]
    assert (stats.frames_received, stats.outside_filter, stats.unknown_ids) == (4, 3, 0)


def test_the_read_socket_is_non_blocking_with_the_configured_receive_buffer() -> None:
    class SocketBus:  # python-can's SocketcanBus keeps its socket here
        def __init__(self) -> None:
            self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    small, default = SocketBus(), SocketBus()
    try:
        kernel_default = default.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        _prepare_read_socket(small, 8192)  # type: ignore[arg-type]
        _prepare_read_socket(default, None)  # type: ignore[arg-type]
        assert not small.socket.getblocking()
        assert not default.socket.getblocking()
        # Linux doubles what is asked (socket(7)); None leaves the kernel's default.
        assert small.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) == 2 * 8192
        assert default.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) == kernel_default
    finally:
        small.socket.close()
        default.socket.close()
