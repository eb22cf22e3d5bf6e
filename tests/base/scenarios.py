"""The back-to-back driver-to-emulator scenarios, shared by the virtual-bus and the vcan0 test modules.

A subclass provides the fixtures `emulator` (an `EmulatorHandle`, reset to power-up state) and
`make_base` (a factory for a `RangerBase` configured for that bus) and the class attribute `TIMEOUT`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import can
import pytest

from agent.base import ranger_codec as rc
from agent.base.ranger_codec import ControlMode, MotionMode, VehicleState
from agent.base.ranger_driver import (
    RECEIVED_IDS,
    RangerBase,
    RangerEnableError,
    RangerEStopError,
    RangerFaultError,
    RangerRcOverrideError,
    RangerState,
)
from agent.types import BodyTwist
from tests.base.rig import EmulatorHandle, wait_until

MakeBase = Callable[..., RangerBase]  # keyword overrides of RangerConfig fields
COMMAND_PERIOD = 0.05  # s between set_twist calls in the drive loops (the agent's control rate)


def _control(mode: ControlMode) -> Callable[[RangerState], bool]:
    return lambda s: s.system is not None and s.system.value.control_mode is mode


def _vehicle(state: VehicleState) -> Callable[[RangerState], bool]:
    return lambda s: s.system is not None and s.system.value.vehicle_state is state


def drive_until(base: RangerBase, twist: BodyTwist, done: Callable[[], bool], timeout: float) -> None:
    """Refresh `twist` at the control rate until `done()`, then command zero."""
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, f"drive with {twist} did not finish within {timeout} s"
        base.set_twist(twist)
        base.clock.sleep(COMMAND_PERIOD)
    base.set_twist(BodyTwist())


def settle(base: RangerBase, emulator: EmulatorHandle, timeout: float) -> dict[str, float]:
    """Keep commanding zero until the emulated base stands still; return its ground truth."""
    deadline = time.monotonic() + timeout
    while True:
        base.set_twist(BodyTwist())
        truth = emulator.snapshot()
        if truth["vx"] == 0.0 and truth["vy"] == 0.0 and truth["wz"] == 0.0:
            break
        assert time.monotonic() < deadline, "the emulated base did not stop"
        base.clock.sleep(COMMAND_PERIOD)
    # Frames arrive in order: once 0x221 reports standstill, every moving one has been integrated.
    still = base.wait_for(
        lambda s: s.motion is not None and s.motion.value == (0.0, 0.0, 0.0, s.motion.value.steering),
        timeout,
        "0x221 to report standstill",
    ).motion
    assert still is not None
    # The 0x311 odometers come on their own schedule: wait for one sent after the standstill.
    base.wait_for(
        lambda s: s.odometers is not None and s.odometers.stamp_ns > still.stamp_ns,
        timeout,
        "0x311 after standstill",
    )
    return truth


class BackToBackScenarios:
    TIMEOUT = 30.0  # s for any awaited event (returns as soon as it happens)
    REFUSED_ENABLE_TIMEOUT = 1.0  # s the driver tries to take control when the test expects a refusal
    DRIVE_TIMEOUT = 120.0  # s for a drive of about 4 s nominal, under pytest's 300 s limit

    def test_actuator_frames_on_the_bus_never_reach_the_decoder_of_a_driver_in_control(
        self, emulator: EmulatorHandle, make_base: MakeBase, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        decoded: list[tuple[int, bytes]] = []
        decode = rc.decode_frame

        def recording(can_id: int, data: bytes | bytearray, **flags: bool) -> rc.Feedback:
            decoded.append((can_id, bytes(data)))
            return decode(can_id, data, **flags)

        monkeypatch.setattr(rc, "decode_frame", recording)
        with make_base() as base:
            sniffer = can.Bus(interface=base.config.interface, channel=base.config.channel)  # unfiltered
            try:
                # A 0x211 after an actuator frame on the bus: once the driver has decoded that very
                # frame, it has been handed every frame before it (one socket keeps the bus order).
                seen_actuator, marker = False, None
                deadline = time.monotonic() + self.TIMEOUT
                while marker is None:
                    assert time.monotonic() < deadline, "no actuator frame, then 0x211, on the bus"
                    msg = sniffer.recv(timeout=1.0)
                    if msg is None:
                        continue
                    seen_actuator = seen_actuator or msg.arbitration_id in rc.ACTUATOR_IDS
                    if seen_actuator and msg.arbitration_id == rc.ID_SYSTEM_STATE:
                        marker = (msg.arbitration_id, bytes(msg.data))
            finally:
                sniffer.shutdown()
            wait_until(lambda: marker in decoded, self.TIMEOUT, "the driver to decode the marker 0x211")
            state = base.state()
        assert {can_id for can_id, _ in decoded} <= RECEIVED_IDS
        assert all(a is None for a in state.actuators + state.drivers)

    def test_open_takes_can_control(self, emulator: EmulatorHandle, make_base: MakeBase) -> None:
        with make_base() as base:
            assert base.system_state().value.control_mode is ControlMode.CAN
            assert emulator.snapshot()["control_mode"] == int(ControlMode.CAN)

    def test_mode_switch_returns_after_the_base_confirms(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            base.set_motion_mode(MotionMode.PARALLEL, timeout=self.TIMEOUT)
            truth = emulator.snapshot()
            assert truth["mode"] == int(MotionMode.PARALLEL)
            assert truth["mode_changing"] is False
            assert base.motion_mode().value.mode is MotionMode.PARALLEL

    def test_drive_one_metre_forward_reads_back_within_two_percent(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            drive_until(
                base,
                BodyTwist(0.25, 0.0, 0.0),
                lambda: base.wheel_odometry().pose.x >= 1.0,
                timeout=self.DRIVE_TIMEOUT,
            )
            truth = settle(base, emulator, self.TIMEOUT)
            odometry = base.wheel_odometry()
            odometer = base.odometer()
            stats = base.state().stats
        seen = f"odometry {odometry.pose}, odometers {odometer}, truth {truth}, driver {stats}"
        # It drove the metre; how far past it depends on how late a loaded machine saw the last frames
        # (the read-back below is what is checked), bounded by the hold time that zeroes the command.
        assert 0.95 <= truth["x"] <= 1.5, seen
        assert odometry.pose.x == pytest.approx(truth["x"], rel=0.02), seen
        assert odometer.distance == pytest.approx(truth["x"], rel=0.02), seen
        assert abs(truth["y"]) < 0.01

    def test_lateral_move_goes_left_and_reads_back(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            drive_until(
                base,
                BodyTwist(0.0, 0.15, 0.0),
                lambda: base.wheel_odometry().pose.y >= 0.3,
                timeout=self.DRIVE_TIMEOUT,
            )
            truth = settle(base, emulator, self.TIMEOUT)
            pose = base.wheel_odometry().pose
            stats = base.state().stats
        seen = f"odometry {pose}, truth {truth}, driver {stats}"
        assert truth["mode"] == int(MotionMode.PARALLEL)
        assert truth["y"] > 0.25, seen
        assert pose.y == pytest.approx(truth["y"], rel=0.03), seen
        assert abs(truth["x"]) < 0.01

    def test_spin_turns_in_place_and_reads_back(self, emulator: EmulatorHandle, make_base: MakeBase) -> None:
        with make_base() as base:
            drive_until(
                base,
                BodyTwist(0.0, 0.0, 0.6),
                lambda: base.wheel_odometry().pose.yaw >= 1.0,
                timeout=self.DRIVE_TIMEOUT,
            )
            truth = settle(base, emulator, self.TIMEOUT)
            pose = base.wheel_odometry().pose
        assert truth["mode"] == int(MotionMode.SPIN)
        assert truth["yaw"] > 0.9
        assert pose.yaw == pytest.approx(truth["yaw"], rel=0.03)
        assert math.hypot(truth["x"], truth["y"]) < 0.005

    def test_unrefreshed_command_falls_back_to_zeros_before_the_base_timeout(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            watchdog_before = emulator.snapshot()["stats"]["watchdog_expiries"]
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            # x, not vx: the base moves for only about the hold time, which a slow poll could miss
            wait_until(lambda: emulator.snapshot()["x"] > 0.0, self.TIMEOUT, "the base to move")
            base.wait_for(lambda s: s.stats.hold_expiries >= 1, self.TIMEOUT, "the hold time to expire")
            wait_until(lambda: emulator.snapshot()["vx"] == 0.0, self.TIMEOUT, "the base to stop")
            assert base.state().sent_twist == BodyTwist()
            # Zeros kept flowing, so the base's own 500 ms command watchdog never had to act.
            assert emulator.snapshot()["stats"]["watchdog_expiries"] == watchdog_before

    def test_rc_override_refuses_motion(self, emulator: EmulatorHandle, make_base: MakeBase) -> None:
        with make_base() as base:
            emulator.set_fault("rc_override", True)
            base.wait_for(_control(ControlMode.REMOTE), self.TIMEOUT, "control mode 3")
            with pytest.raises(RangerRcOverrideError, match="SWB"):
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))

    def test_rc_override_at_open_names_the_reason(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        emulator.set_fault("rc_override", True)
        with pytest.raises(RangerEnableError, match="RC override"):
            make_base(enable_timeout=self.REFUSED_ENABLE_TIMEOUT).open()

    def test_control_returns_after_rc_override_is_released(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            emulator.set_fault("rc_override", True)
            base.wait_for(_control(ControlMode.REMOTE), self.TIMEOUT, "control mode 3")
            emulator.set_fault("rc_override", False)
            base.wait_for(_control(ControlMode.CAN), self.TIMEOUT, "the driver to re-enable CAN control")

    def test_estop_refuses_motion(self, emulator: EmulatorHandle, make_base: MakeBase) -> None:
        with make_base() as base:
            emulator.set_fault("estop", True)
            base.wait_for(_vehicle(VehicleState.ESTOP), self.TIMEOUT, "the e-stop state")
            with pytest.raises(RangerEStopError):
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))

    def test_motor_fault_refuses_motion_until_errors_are_cleared(
        self, emulator: EmulatorHandle, make_base: MakeBase
    ) -> None:
        with make_base() as base:
            emulator.set_fault("motor_fault", 2)
            base.wait_for(_vehicle(VehicleState.FAULT), self.TIMEOUT, "the fault state")
            with pytest.raises(RangerFaultError, match="motor 2 communication fault"):
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            base.clear_errors(timeout=self.TIMEOUT)
            assert base.set_twist(BodyTwist(0.2, 0.0, 0.0)).vx > 0.0
