"""The 0x311 cross-check of the dead-reckoned pose: pure window arithmetic, then the driver's use of it."""

from __future__ import annotations

import itertools
import math
import time

import can
import pytest

from agent.base import ranger_codec as rc
from agent.base.odometer_check import OdometerWindow, close_window, int32_delta_m, odometer_motion, rescaled
from agent.base.ranger_driver import RangerBase, RangerConfig, RangerState
from agent.base.ranger_kinematics import SPIN_RIM_RADIUS
from agent.types import Pose2D
from firmware_shims.ranger import wire

pytestmark = pytest.mark.unit

_channels = itertools.count()
TOLERANCE = {"tolerance_m": 0.005, "tolerance_ratio": 0.03, "rim_radius_m": SPIN_RIM_RADIUS}


def test_int32_odometers_are_differenced_across_the_wrap() -> None:
    assert int32_delta_m(-(2**31) + 5, 2**31 - 5) == pytest.approx(0.010)
    assert int32_delta_m(1000, 3000) == pytest.approx(-2.0)


def test_the_sides_mean_is_the_path_and_their_half_difference_the_rim_travel() -> None:
    path, spin = odometer_motion(0.2, 0.4, 0.3)
    assert path == pytest.approx(0.3)
    assert spin == pytest.approx(0.1 / 0.3)


def test_a_window_that_lost_half_its_frames_is_rescaled_to_the_odometers() -> None:
    anchor = Pose2D(1.0, 2.0, math.pi / 2)
    window = OdometerWindow(anchor, 1000, 1000).advanced(path_m=0.05, spin_rad=0.0)
    integrated = anchor.compose(Pose2D(0.05, 0.0, 0.0))  # 5 cm forward in the anchor's frame
    verdict = close_window(window, integrated, left_mm=1100, right_mm=1100, correct=True, **TOLERANCE)
    assert verdict.disagrees
    assert verdict.odometer_path_m == pytest.approx(0.1)
    assert (verdict.pose.x, verdict.pose.y, verdict.pose.yaw) == pytest.approx((1.0, 2.1, math.pi / 2))


def test_flagging_keeps_the_integrated_pose() -> None:
    anchor = Pose2D(0.0, 0.0, 0.0)
    window = OdometerWindow(anchor, 0, 0).advanced(path_m=0.05, spin_rad=0.0)
    integrated = Pose2D(0.05, 0.0, 0.0)
    verdict = close_window(window, integrated, left_mm=100, right_mm=100, correct=False, **TOLERANCE)
    assert verdict.disagrees
    assert verdict.pose == integrated


def test_paths_within_the_tolerance_agree_and_correct_only_the_residual() -> None:
    window = OdometerWindow(Pose2D(0.0, 0.0, 0.0), 0, 0).advanced(path_m=0.099, spin_rad=0.0)
    verdict = close_window(
        window, Pose2D(0.099, 0.0, 0.0), left_mm=100, right_mm=100, correct=True, **TOLERANCE
    )
    assert not verdict.disagrees
    assert verdict.pose.x == pytest.approx(0.100)


def test_an_ackermann_arc_scales_its_heading_change_with_its_length() -> None:
    window = OdometerWindow(Pose2D(0.0, 0.0, 0.0), 0, 0).advanced(path_m=0.1, spin_rad=0.0)
    verdict = close_window(
        window, Pose2D(0.1, 0.0, 0.2), left_mm=200, right_mm=200, correct=True, **TOLERANCE
    )
    assert verdict.pose.yaw == pytest.approx(0.4)


def test_a_spin_is_rescaled_in_heading_only() -> None:
    window = OdometerWindow(Pose2D(0.0, 0.0, 0.0), 0, 0).advanced(path_m=0.0, spin_rad=0.5)
    rim_mm = round(1.0 * SPIN_RIM_RADIUS * 1000)  # the odometers turned 1 rad
    verdict = close_window(
        window, Pose2D(0.0, 0.0, 0.5), left_mm=-rim_mm, right_mm=rim_mm, correct=True, **TOLERANCE
    )
    assert verdict.disagrees
    assert verdict.pose.yaw == pytest.approx(1.0, abs=2e-3)
    assert (verdict.pose.x, verdict.pose.y) == (0.0, 0.0)


def test_odometers_that_run_backwards_against_the_integration_are_flagged_not_applied() -> None:
    window = OdometerWindow(Pose2D(0.0, 0.0, 0.0), 0, 0).advanced(path_m=0.1, spin_rad=0.0)
    verdict = close_window(
        window, Pose2D(0.1, 0.0, 0.0), left_mm=-100, right_mm=-100, correct=True, **TOLERANCE
    )
    assert verdict.disagrees
    assert verdict.pose == Pose2D(0.1, 0.0, 0.0)


def test_odometers_that_rolled_while_every_0x221_was_lost_are_applied_along_the_last_travel() -> None:
    # A stall dropped every 0x221 of a short creep backwards: 0x221 integrated nothing, the odometers
    # rolled -35 mm. Along the last direction of travel (+x for a positive speed) that is 3.5 cm back.
    window = OdometerWindow(Pose2D(0.2, 0.1, 0.0), 0, 0)
    verdict = close_window(
        window,
        Pose2D(0.2, 0.1, 0.0),
        left_mm=-35,
        right_mm=-35,
        correct=True,
        direction=(1.0, 0.0),
        **TOLERANCE,
    )
    assert verdict.disagrees
    assert (verdict.pose.x, verdict.pose.y, verdict.pose.yaw) == pytest.approx((0.165, 0.1, 0.0))
    # Without a direction of travel nothing says where the base went: the pose is kept, and flagged.
    blind = close_window(window, Pose2D(0.2, 0.1, 0.0), left_mm=-35, right_mm=-35, correct=True, **TOLERANCE)
    assert blind.disagrees
    assert blind.pose == Pose2D(0.2, 0.1, 0.0)


def test_rescaled_is_identity_at_unit_factors() -> None:
    anchor, pose = Pose2D(0.3, -0.2, 1.0), Pose2D(0.5, 0.1, 1.4)
    kept = rescaled(anchor, pose, translation=1.0, rotation=1.0)
    assert (kept.x, kept.y, kept.yaw) == pytest.approx((pose.x, pose.y, pose.yaw))


# --- the driver: a listen-only RangerBase fed crafted frames with chosen bus stamps --------------------


def _send(sender: can.BusABC, t0: float, frames: list[tuple[float, int, bytes]]) -> None:
    """Each (seconds after `t0`, id, data) as a frame with that bus stamp."""
    for at, can_id, data in frames:
        sender.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False, timestamp=t0 + at))


def _replay(channel: str, check: str) -> tuple[RangerState, Pose2D]:
    """0x221 at 0.25 m/s, then one second with no 0x221 (beyond max_integration_gap), then a stop; the
    odometers rolled 0.252 m in all. Returns the state after the last 0x311 and the dead-reckoned pose."""
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    t0 = time.time() - 3.0  # in the past, within max_bus_stamp_age
    frames = [
        (0.00, rc.ID_MOTION_MODE_STATE, wire.motion_mode_state(0, False)),
        (0.00, rc.ID_MOTION_STATE, wire.motion_state(0.25, 0.0, 0.0, 0.0)),
        (0.01, rc.ID_ODOMETRY, wire.odometry(0, 0)),
        (1.00, rc.ID_MOTION_STATE, wire.motion_state(0.25, 0.0, 0.0, 0.0)),
        (1.02, rc.ID_MOTION_STATE, wire.motion_state(0.0, 0.0, 0.0, 0.0)),
        (1.03, rc.ID_ODOMETRY, wire.odometry(252, 252)),
    ]
    config = RangerConfig(interface="virtual", channel=channel, take_control=False, odometer_check=check)  # type: ignore[arg-type]
    try:
        with RangerBase(config) as base:
            _send(sender, t0, frames)
            state = base.wait_for(
                lambda s: s.odometers is not None and s.odometers.value.left_mm == 252, 10.0, "the last 0x311"
            )
            return state, base.wheel_odometry().pose
    finally:
        sender.shutdown()


def test_a_gap_in_0x221_is_recovered_from_the_odometers_when_correcting() -> None:
    channel = f"odometer-correct-{next(_channels)}"
    state, pose = _replay(channel, "correct")
    assert state.stats.integration_gaps == 1  # 1.0 s between 0x221 frames, integrated as 0.5 s
    assert state.stats.odometer_windows == 1
    assert state.stats.odometer_disagreements == 1
    assert state.stats.odometer_corrections == 1  # WheelOdometry.corrections: a reader bridges it
    assert pose.x == pytest.approx(0.252, abs=1e-6)


def test_flagging_counts_the_gap_and_keeps_the_dead_reckoned_pose() -> None:
    channel = f"odometer-flag-{next(_channels)}"
    state, pose = _replay(channel, "flag")
    assert state.stats.odometer_disagreements == 1
    assert state.stats.odometer_corrections == 0
    # 0.5 s (the gap bound) at 0.25 m/s, then the 20 ms ramp down: 0.125 + 0.0025 m.
    assert pose.x == pytest.approx(0.1275, abs=1e-6)


def test_off_checks_nothing() -> None:
    channel = f"odometer-off-{next(_channels)}"
    state, pose = _replay(channel, "off")
    assert state.stats.odometer_windows == 0
    assert pose.x == pytest.approx(0.1275, abs=1e-6)


def test_a_creep_whose_0x221_were_all_lost_is_found_by_the_odometers_before_the_pose_is_settled() -> None:
    # 0.25 m/s backwards for 0.4 s (seen), a stop and a 0x311 that checks it; then a creep whose every
    # 0x221 was lost in a stall: only zero-speed 0x221 arrive, and the odometers rolled 35 mm more.
    channel = f"odometer-unseen-{next(_channels)}"
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    t0 = time.time() - 3.0  # in the past, within max_bus_stamp_age
    before = [
        (0.00, rc.ID_MOTION_MODE_STATE, wire.motion_mode_state(0, False)),
        (0.00, rc.ID_MOTION_STATE, wire.motion_state(0.0, 0.0, 0.0, 0.0)),
        (0.01, rc.ID_ODOMETRY, wire.odometry(0, 0)),
        *((0.02 + 0.05 * i, rc.ID_MOTION_STATE, wire.motion_state(-0.25, 0.0, 0.0, 0.0)) for i in range(9)),
        (0.45, rc.ID_MOTION_STATE, wire.motion_state(0.0, 0.0, 0.0, 0.0)),
        (0.50, rc.ID_ODOMETRY, wire.odometry(-107, -107)),  # the wheels' own count of the seen motion
        (1.00, rc.ID_MOTION_STATE, wire.motion_state(0.0, 0.0, 0.0, 0.0)),
    ]
    after = [(1.50, rc.ID_MOTION_STATE, wire.motion_state(0.0, 0.0, 0.0, 0.0))]
    last = (1.55, rc.ID_ODOMETRY, wire.odometry(-142, -142))
    config = RangerConfig(interface="virtual", channel=channel, take_control=False, odometer_check="correct")

    try:
        with RangerBase(config) as base:
            _send(sender, t0, before + after)
            base.wait_for(lambda s: s.stats.frames_decoded >= len(before + after), 10.0, "the frames before")
            seen = base.wheel_odometry().pose
            assert seen.x == pytest.approx(-0.107, abs=1e-6)  # the seen motion, checked by the first 0x311
            # 1.2 s after t0 on the driver's clock, which its frames' stamps are mapped onto.
            since_ns = base.clock.now_ns() - round((time.time() - (t0 + 1.2)) * 1e9)
            assert base.odometry_settled()  # nothing unchecked in the window
            assert not base.odometry_settled(since_ns=since_ns)  # but no 0x311 since the creep
            _send(sender, t0, [last])
            base.wait_for(
                lambda s: s.odometers is not None and s.odometers.value.left_mm == -142,
                10.0,
                "the last 0x311",
            )
            assert base.odometry_settled(since_ns=since_ns)
            pose = base.wheel_odometry().pose
    finally:
        sender.shutdown()
    assert pose.x == pytest.approx(-0.142, abs=1e-6)  # the creep applied along the last travel, backwards
    assert pose.y == pytest.approx(0.0, abs=1e-9)
