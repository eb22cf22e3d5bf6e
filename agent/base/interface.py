"""`MobileBase`: what the agent needs from an SE(2) velocity-controlled base.

Backends (the Ranger Mini 2 CAN driver, the simulated base) implement the `_`-hooks; the public
methods here own the behaviour every backend shares: speed limits and the safety latch in the send
path, and the lifecycle.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

from agent.lifecycle import Lifecycle
from agent.ranges import check_ranges, positive
from agent.safety import SafetyMonitor
from agent.taps import NO_TAP, Tap
from agent.types import ZERO_BODY_TWIST, BodyTwist, Pose2D

# The Ranger Mini 2's ceilings (../shared/specs/ranger-mini-2-can.md §1.3): ranger_ros2's clamps, linear
# 1.5 m/s and spin yaw rate 4.8 rad/s. They are driver constants, UNCONFIRMED as firmware limits; the
# spec's 2.6 m/s "max" is the brochure's, above what any driver of the RM2 sends.
RANGER_MAX_LINEAR = 1.5  # m/s
RANGER_MAX_ANGULAR = 4.8  # rad/s

# "At rest": a creep, not a motion; below these the servos that wait for the base to stop (the return to
# start's settle, the primitives' alignment on late feedback) count it as stopped.
REST_LINEAR_SPEED = 0.005  # m/s
REST_ANGULAR_SPEED = 0.01  # rad/s

_RANGER_LINEAR = "Ranger Mini 2: ranger_ros2's 1.5 m/s clamp (firmware limit UNCONFIRMED)"
_RANGER_ANGULAR = "Ranger Mini 2: ranger_ros2's 4.8 rad/s spin clamp (firmware limit UNCONFIRMED)"
_NO_ACCEL_FIGURE = "no vendor figure (UNCONFIRMED): 1.5 m/s in 0.75 s, a full turn-rate in 1 s"


@dataclass(frozen=True, kw_only=True)
class BaseLimits:
    """Speed and acceleration limits applied in the send path of every base backend."""

    max_linear_speed: float = positive(0.5, RANGER_MAX_LINEAR, "m/s", _RANGER_LINEAR)  # norm of (vx, vy)
    max_angular_speed: float = positive(1.0, RANGER_MAX_ANGULAR, "rad/s", _RANGER_ANGULAR)
    max_linear_accel: float = positive(1.0, 2.0, "m/s²", _NO_ACCEL_FIGURE)
    max_angular_accel: float = positive(2.0, 5.0, "rad/s²", _NO_ACCEL_FIGURE)

    def __post_init__(self) -> None:
        check_ranges(self)

    def clamp_speed(self, twist: BodyTwist) -> BodyTwist:
        """Scale (vx, vy) down to the linear limit, keeping direction; clip wz."""
        speed = math.hypot(twist.vx, twist.vy)
        scale = min(1.0, self.max_linear_speed / speed) if speed > 0.0 else 1.0
        wz = max(-self.max_angular_speed, min(self.max_angular_speed, twist.wz))
        return BodyTwist(twist.vx * scale, twist.vy * scale, wz)


class WheelOdometry(NamedTuple):
    """The base's own estimate: pose in its odom frame and measured body twist, with receive time.

    `corrections` counts the times the backend has corrected its pose since it opened (the Ranger's
    0x311 check, agent/base/odometer_check.py): a reader that integrates the twist takes the pose's
    increment across a change of it, or the correction never reaches its estimate.
    """

    stamp_ns: int
    pose: Pose2D
    twist: BodyTwist
    corrections: int = 0


class MobileBase(Lifecycle):
    """An omni base commanded by body twist; stops on its own when the agent stops refreshing.

    `tap` sees every twist sent and every odometry sample read (`Robot` sets it to its hub).
    """

    tap: Tap = NO_TAP

    def __init__(self, *, limits: BaseLimits, safety: SafetyMonitor | None = None) -> None:
        self.limits = limits
        self.safety = safety
        if safety is not None:
            safety.add_stop_hook(self.stop)

    def set_twist(self, twist: BodyTwist) -> BodyTwist:
        """Command `twist` until refreshed; returns what the backend will actually send after limits.

        Raises `SafetyTripError` while a safety trip is latched, and `ValueError` for a non-finite
        twist (NaN passes every comparison of the speed clamp); both command zero first.
        """
        self._require_open()
        if not all(math.isfinite(v) for v in twist):
            self._set_twist(ZERO_BODY_TWIST)
            raise ValueError(f"non-finite twist {twist}: refused before the wire; commanding zero")
        if self.safety is not None and self.safety.tripped:
            self._set_twist(ZERO_BODY_TWIST)
            self.safety.require_clear()
        sent = self._set_twist(self.limits.clamp_speed(twist))
        self.tap.base_command(self.tap.now_ns(), sent)
        return sent

    def stop(self) -> None:
        """Command zero motion now. Safe to call from any thread and when closed."""
        if self.is_open:
            self.tap.base_command(self.tap.now_ns(), self._set_twist(ZERO_BODY_TWIST))

    def wheel_odometry(self, max_age_s: float | None = None) -> WheelOdometry:
        """The newest odometry; raises `StaleDataError` if older than `max_age_s`."""
        self._require_open()
        odom = self._wheel_odometry(max_age_s)
        self.tap.wheel_odometry(odom)
        return odom

    def odometry_settled(self, since_ns: int | None = None) -> bool:
        """Whether `wheel_odometry`'s pose is final for the motion so far: False while the backend
        still holds motion it will check against the base's own odometers, and may correct the pose
        (the Ranger's 0x311 window), and, with `since_ns` (a time on the wheel odometry's stamps), until
        the odometers have checked it on a frame stamped then or later: motion whose speed frames were
        all lost shows only there. A backend that never corrects its pose later is always settled."""
        return True

    @abstractmethod
    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        """Hand a speed-clamped twist to the backend; apply acceleration limits; return what is sent."""

    @abstractmethod
    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry: ...
