"""Twist-to-mode mapping (spec §4) and the odometry maths (§3)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.base.ranger_codec import MotionMode
from agent.base.ranger_kinematics import (
    MAX_ACKERMANN_STEER,
    MIN_TURN_RADIUS,
    SPIN_RIM_RADIUS,
    ParallelReverse,
    WireMotion,
    ackermann_steering,
    ackermann_yaw_rate,
    integrate_twist,
    twist_to_wire,
    wire_to_twist,
)
from agent.types import BodyTwist, Pose2D

pytestmark = pytest.mark.unit

ACK = MotionMode.DUAL_ACKERMANN


def test_pure_forward_is_ackermann_straight() -> None:
    assert twist_to_wire(BodyTwist(0.3, 0.0, 0.0), current_mode=ACK) == WireMotion(ACK, 0.3, 0.0, 0.0, 0.0)


def test_pure_backward_is_ackermann_straight_reverse() -> None:
    wire = twist_to_wire(BodyTwist(-0.3, 0.0, 0.0), current_mode=MotionMode.SPIN)
    assert wire == WireMotion(ACK, -0.3, 0.0, 0.0, 0.0)


def test_zero_twist_keeps_the_current_mode() -> None:
    assert twist_to_wire(BodyTwist(), current_mode=MotionMode.PARALLEL).mode is MotionMode.PARALLEL


def test_gentle_turn_uses_the_inner_wheel_angle_that_gives_the_yaw_rate() -> None:
    wire = twist_to_wire(BodyTwist(0.4, 0.0, 0.4), current_mode=ACK)
    assert wire.mode is ACK
    assert wire.steering > 0.0
    assert ackermann_yaw_rate(wire.linear, wire.steering) == pytest.approx(0.4)


def test_tight_turn_switches_to_spin_with_the_yaw_rate_in_angular() -> None:
    wire = twist_to_wire(BodyTwist(0.1, 0.0, 1.0), current_mode=ACK)
    assert wire == WireMotion(MotionMode.SPIN, 0.0, 1.0, 0.0, 0.0)


def test_spin_rim_speed_option_fills_the_lateral_field() -> None:
    wire = twist_to_wire(BodyTwist(0.0, 0.0, 1.0), current_mode=ACK, spin_field="lateral_rim_speed")
    assert wire == WireMotion(MotionMode.SPIN, 0.0, 0.0, pytest.approx(SPIN_RIM_RADIUS), 0.0)


def test_turn_at_the_minimum_radius_stays_ackermann_within_the_steering_limit() -> None:
    wire = twist_to_wire(BodyTwist(MIN_TURN_RADIUS, 0.0, 0.999), current_mode=ACK)
    assert wire.mode is ACK
    assert abs(wire.steering) <= MAX_ACKERMANN_STEER


def test_pure_lateral_is_parallel_at_the_heading_limit() -> None:
    wire = twist_to_wire(BodyTwist(0.0, 0.2, 0.0), current_mode=ACK)
    assert wire.mode is MotionMode.PARALLEL
    assert wire.linear == pytest.approx(0.2)
    assert wire.steering == pytest.approx(1.570)


@pytest.mark.parametrize("parallel_reverse", ["negate", "geometric"])
@pytest.mark.parametrize("last_vx_sign", [1.0, -1.0], ids=["after-forward", "after-reversing"])
@pytest.mark.parametrize("vy", [0.2, -0.2])
def test_pure_lateral_moves_the_way_asked_after_either_direction(
    vy: float, last_vx_sign: float, parallel_reverse: ParallelReverse
) -> None:
    wire = twist_to_wire(
        BodyTwist(0.0, vy, 0.0),
        current_mode=ACK,
        last_nonzero_vx_sign=last_vx_sign,
        parallel_reverse=parallel_reverse,
    )
    assert wire.mode is MotionMode.PARALLEL
    twist = wire_to_twist(wire, parallel_reverse=parallel_reverse)
    assert twist == pytest.approx((0.0, vy, 0.0), abs=2e-3 * abs(vy))


@pytest.mark.parametrize("parallel_reverse", ["negate", "geometric"])
def test_pure_lateral_after_reversing_keeps_the_reversing_speed_sign(
    parallel_reverse: ParallelReverse,
) -> None:
    # The limit of the reversing mapping as vx -> -0: the wheels stay on the side they stood on.
    wire = twist_to_wire(
        BodyTwist(0.0, 0.2, 0.0),
        current_mode=ACK,
        last_nonzero_vx_sign=-1.0,
        parallel_reverse=parallel_reverse,
    )
    reversing = twist_to_wire(BodyTwist(-1e-6, 0.2, 0.0), current_mode=ACK, parallel_reverse=parallel_reverse)
    assert (wire.linear, wire.steering) == pytest.approx((reversing.linear, reversing.steering), abs=1e-3)


def test_ros_mapping_negates_the_heading_when_reversing() -> None:
    wire = twist_to_wire(BodyTwist(-0.2, 0.2, 0.0), current_mode=ACK, parallel_reverse="negate")
    assert wire.linear < 0.0
    assert wire.steering == pytest.approx(math.pi / 4)


def test_default_mapping_gives_the_requested_twist_under_the_default_odometry_when_reversing() -> None:
    wire = twist_to_wire(BodyTwist(-0.2, 0.2, 0.0), current_mode=ACK)
    assert wire_to_twist(wire) == pytest.approx((-0.2, 0.2, 0.0))


def test_default_odometry_reads_parallel_feedback_as_the_spec_model() -> None:
    # §3/§4: body velocity = speed·(cosφ, sinφ), whatever the sign of the speed.
    twist = wire_to_twist(WireMotion(MotionMode.PARALLEL, -0.2, 0.0, 0.0, 0.5))
    assert twist == pytest.approx((-0.2 * math.cos(0.5), -0.2 * math.sin(0.5), 0.0))


speeds = st.floats(min_value=-1.0, max_value=1.0).filter(lambda v: abs(v) > 1e-3)


@pytest.mark.parametrize("parallel_reverse", ["negate", "geometric"])
@settings(deadline=None, derandomize=True)
@given(st.one_of(st.just(0.0), speeds), speeds, st.sampled_from([1.0, -1.0]))
def test_parallel_mapping_round_trips_through_the_odometry_of_the_same_convention(
    parallel_reverse: ParallelReverse, vx: float, vy: float, last_vx_sign: float
) -> None:
    wire = twist_to_wire(
        BodyTwist(vx, vy, 0.0),
        current_mode=ACK,
        last_nonzero_vx_sign=last_vx_sign,
        parallel_reverse=parallel_reverse,
    )
    twist = wire_to_twist(wire, parallel_reverse=parallel_reverse)
    assert twist == pytest.approx((vx, vy, 0.0), abs=2e-3 * math.hypot(vx, vy))


@settings(deadline=None, derandomize=True)
@given(speeds, st.floats(min_value=-0.8, max_value=0.8).filter(lambda w: abs(w) > 1e-3))
def test_ackermann_or_spin_mapping_keeps_the_yaw_rate(vx: float, wz: float) -> None:
    wire = twist_to_wire(BodyTwist(vx, 0.0, wz), current_mode=ACK)
    assert wire.mode in (ACK, MotionMode.SPIN)
    assert wire_to_twist(wire).wz == pytest.approx(wz, rel=1e-6)


def test_integrating_a_turn_follows_the_arc() -> None:
    pose = integrate_twist(Pose2D(0.0, 0.0, 0.0), BodyTwist(1.0, 0.0, math.pi / 2), 1.0)
    radius = 1.0 / (math.pi / 2)
    assert pose == pytest.approx((radius, radius, math.pi / 2), abs=1e-9)


def test_integrating_a_lateral_twist_moves_in_y() -> None:
    pose = integrate_twist(Pose2D(1.0, 0.0, math.pi / 2), BodyTwist(0.0, 0.5, 0.0), 2.0)
    assert pose == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-9)


@settings(deadline=None, derandomize=True)
@given(speeds, st.floats(min_value=-1.0, max_value=1.0))
def test_ackermann_steering_inverts_the_yaw_rate_down_to_the_minimum_radius(v: float, wz: float) -> None:
    steering = ackermann_steering(v, wz)
    assert abs(steering) <= MAX_ACKERMANN_STEER
    reachable = v != 0.0 and abs(v) / max(abs(wz), 1e-12) >= MIN_TURN_RADIUS
    if reachable:
        assert ackermann_yaw_rate(v, steering) == pytest.approx(wz, abs=1e-9)
    else:  # tighter than the base can steer: held at the limit, never the other way
        assert abs(ackermann_yaw_rate(v, steering)) <= abs(wz) + 1e-9
