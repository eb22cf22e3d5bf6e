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
from agent.safety import SafetyMonitor
from agent.taps import NO_TAP, Tap
from agent.types import ZERO_BODY_TWIST, BodyTwist, Pose2D


@dataclass(frozen=True, kw_only=True)
class BaseLimits:
    """Speed and acceleration limits applied in the send path of every base backend."""

    max_linear_speed: float = 0.5  # m/s, norm of (vx, vy)
    max_angular_speed: float = 1.0  # rad/s
    max_linear_accel: float = 1.0  # m/s²
    max_angular_accel: float = 2.0  # rad/s²

    def __post_init__(self) -> None:
        for name in ("max_linear_speed", "max_angular_speed", "max_linear_accel", "max_angular_accel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive number")

    def clamp_speed(self, twist: BodyTwist) -> BodyTwist:
        """Scale (vx, vy) down to the linear limit, keeping direction; clip wz."""
        speed = math.hypot(twist.vx, twist.vy)
        scale = min(1.0, self.max_linear_speed / speed) if speed > 0.0 else 1.0
        wz = max(-self.max_angular_speed, min(self.max_angular_speed, twist.wz))
        return BodyTwist(twist.vx * scale, twist.vy * scale, wz)


class WheelOdometry(NamedTuple):
    """The base's own estimate: pose in its odom frame and measured body twist, with receive time."""

    stamp_ns: int
    pose: Pose2D
    twist: BodyTwist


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

    @abstractmethod
    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        """Hand a speed-clamped twist to the backend; apply acceleration limits; return what is sent."""

    @abstractmethod
    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry: ...
