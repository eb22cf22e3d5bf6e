"""Ranger Mini 2 motion modes: which mode a body twist selects, and what wheel odometry measures in it.

The base accepts one mode per command (ranger-mini-2-can.md §4). In each mode some components of the
body twist are known to be zero rather than measured, which the fusion filter uses as a tight
measurement; the decoded 0x221 feedback is read per mode as in §3.
"""

from __future__ import annotations

import enum
import math

from agent.types import BodyTwist

# ranger-mini-2-can.md §4: the radius at the 0.6981 rad inner-angle limit; below it the driver spins.
MIN_TURN_RADIUS_M = 0.4764


class MotionMode(enum.Enum):
    """What the base was doing when a wheel-odometry sample was taken (0x141 / 0x291 codes in §1.5).

    `UNKNOWN` treats all three twist components as measured (a generic omni base, or no hint).
    """

    UNKNOWN = "unknown"
    ACKERMANN = "ackermann"  # vx measured, vy = 0, wz derived from the steering angle
    PARALLEL = "parallel"  # vx, vy measured, wz = 0
    SPIN = "spin"  # vx = vy = 0, wz measured
    PARK = "park"  # wheels locked: all zero
    STOPPED = "stopped"  # zero command: all zero (the base holds still)


def mode_for_twist(twist: BodyTwist, min_turn_radius_m: float = MIN_TURN_RADIUS_M) -> MotionMode:
    """The mode the Ranger driver picks for `twist` (ranger-mini-2-can.md §4, steps 1-2)."""
    if twist.is_zero():
        return MotionMode.STOPPED
    if twist.vy != 0.0:
        return MotionMode.PARALLEL
    if twist.wz == 0.0:
        return MotionMode.ACKERMANN  # straight line: zero steering
    turn_radius = abs(twist.vx) / abs(twist.wz)  # R = |vx| / |wz|
    if turn_radius < min_turn_radius_m:
        return MotionMode.SPIN
    return MotionMode.ACKERMANN


def realisable_twist(twist: BodyTwist, min_turn_radius_m: float = MIN_TURN_RADIUS_M) -> BodyTwist:
    """The part of `twist` the selected mode actually drives (parallel drops wz, spin drops vx, vy)."""
    mode = mode_for_twist(twist, min_turn_radius_m)
    if mode is MotionMode.PARALLEL:
        return BodyTwist(twist.vx, twist.vy, 0.0)
    if mode is MotionMode.SPIN:
        return BodyTwist(0.0, 0.0, twist.wz)
    if mode is MotionMode.ACKERMANN:
        return BodyTwist(twist.vx, 0.0, twist.wz)
    return BodyTwist()


def ackermann_yaw_rate(vx: float, inner_steer_rad: float, wheelbase_m: float, track_m: float) -> float:
    """Yaw rate of the dual-Ackermann model from the 0x221 feedback (ROS1 ranger_ros, §3).

    θ̇ = sgn(φ)·2v / (L/|tan φ| + W), with φ the inner wheel angle; 0 for straight steering.
    """
    if inner_steer_rad == 0.0:
        return 0.0
    return math.copysign(2.0 * vx / (wheelbase_m / abs(math.tan(inner_steer_rad)) + track_m), inner_steer_rad)
