"""Ranger Mini 2 motion modes: which mode a body twist selects, and what wheel odometry measures in it.

The base accepts one mode per command (ranger-mini-2-can.md §4). In each mode some components of the
body twist are known to be zero rather than measured, which the fusion filter uses as a tight
measurement; the decoded 0x221 feedback is read per mode as in §3.
"""

from __future__ import annotations

import enum

from agent.base import ranger_codec as rc
from agent.base.ranger_kinematics import twist_to_wire
from agent.types import BodyTwist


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


_FROM_WIRE = {
    rc.MotionMode.DUAL_ACKERMANN: MotionMode.ACKERMANN,
    rc.MotionMode.PARALLEL: MotionMode.PARALLEL,
    rc.MotionMode.SPIN: MotionMode.SPIN,
}


def mode_for_twist(twist: BodyTwist) -> MotionMode:
    """The mode the Ranger driver picks for `twist` (ranger-mini-2-can.md §4): its own rule, reused."""
    if twist.is_zero():
        return MotionMode.STOPPED
    # The driver picks only these three for a non-zero twist; the current mode matters only for zero.
    return _FROM_WIRE[twist_to_wire(twist, current_mode=rc.MotionMode.DUAL_ACKERMANN).mode]


def realisable_twist(twist: BodyTwist) -> BodyTwist:
    """The part of `twist` the selected mode actually drives (parallel drops wz, spin drops vx, vy)."""
    mode = mode_for_twist(twist)
    if mode is MotionMode.PARALLEL:
        return BodyTwist(twist.vx, twist.vy, 0.0)
    if mode is MotionMode.SPIN:
        return BodyTwist(0.0, 0.0, twist.wz)
    if mode is MotionMode.ACKERMANN:
        return BodyTwist(twist.vx, 0.0, twist.wz)
    return BodyTwist()
