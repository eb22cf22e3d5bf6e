"""`Arm`: what the agent needs from a velocity-controlled arm with a gripper and current sensing.

Backends (the xArm driver, the simulated arm) implement the `_`-hooks. Every current sample a backend
receives goes through `_on_currents`, which feeds the safety monitor; a trip stops every device.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass
from typing import Literal

from agent.lifecycle import Lifecycle
from agent.ranges import check_ranges, positive
from agent.safety import JointCurrents, SafetyMonitor
from agent.taps import NO_TAP, Tap
from agent.types import ZERO_TWIST_3D, Pose3D, Twist3D

Frame = Literal["base", "tool"]

# The xArm's own speed limits as its controller reports them (../shared/specs/xarm-tcp.md §4.4, the
# rich report's limits): TCP at most 1000 mm/s, joints at most 3.14 rad/s. The controller's TCP
# rotation-speed limit is not in the report; the joint limit stands in for it (UNCONFIRMED).
XARM_MAX_TCP_SPEED = 1.0  # m/s
XARM_MAX_JOINT_SPEED = 3.14  # rad/s
_XARM_TCP = "xArm TCP speed limit, 1000 mm/s"
_XARM_ROTATION = "xArm joint speed limit 3.14 rad/s (its TCP rotation limit is UNCONFIRMED)"


@dataclass(frozen=True, kw_only=True)
class ArmLimits:
    """End-effector speed limits applied in the send path of every arm backend."""

    max_linear_speed: float = positive(0.10, XARM_MAX_TCP_SPEED, "m/s", _XARM_TCP)  # norm of (vx, vy, vz)
    max_angular_speed: float = positive(0.8, XARM_MAX_JOINT_SPEED, "rad/s", _XARM_ROTATION)  # norm of w
    # Every velocity command stops by itself after this (the xArm's per-command `duration`): the time
    # the arm can go on moving once the agent stops talking to it.
    max_command_duration: float = positive(0.5, 1.0, "s", "a hold time: a second or less")

    def __post_init__(self) -> None:
        check_ranges(self)

    def clamp(self, twist: Twist3D) -> Twist3D:
        """Scale the linear and angular parts down to their limits, keeping direction."""
        lin = math.sqrt(twist.vx**2 + twist.vy**2 + twist.vz**2)
        ang = math.sqrt(twist.wx**2 + twist.wy**2 + twist.wz**2)
        ls = min(1.0, self.max_linear_speed / lin) if lin > 0.0 else 1.0
        as_ = min(1.0, self.max_angular_speed / ang) if ang > 0.0 else 1.0
        return Twist3D(
            twist.vx * ls, twist.vy * ls, twist.vz * ls, twist.wx * as_, twist.wy * as_, twist.wz * as_
        )


class Arm(Lifecycle):
    """A 6-DoF arm commanded by end-effector twist, with a gripper and joint-current reports.

    `tap` sees every command given to the backend and every current report (`Robot` sets it).
    """

    tap: Tap = NO_TAP

    def __init__(self, *, limits: ArmLimits, safety: SafetyMonitor) -> None:
        self.limits = limits
        self.safety = safety
        safety.add_stop_hook(self.stop)

    def set_ee_twist(
        self, twist: Twist3D, *, frame: Frame = "base", duration_s: float | None = None
    ) -> Twist3D:
        """Command an end-effector twist in the arm base frame or the tool frame.

        The command stops by itself after `duration_s` (at most `limits.max_command_duration`).
        Returns what was sent after limits; raises `SafetyTripError` while a trip is latched, and
        `ValueError` for a non-finite twist or duration: neither the clamp nor `min`/`max` can bound
        NaN, and a NaN duration would turn the firmware's auto-stop off.
        """
        self._require_open()
        if self.safety.tripped:
            self._stop()
            self.safety.require_clear()
        if not all(math.isfinite(v) for v in twist):
            raise ValueError(f"non-finite twist {twist}: refused before the wire")
        hold = self.limits.max_command_duration if duration_s is None else duration_s
        if math.isnan(hold):
            raise ValueError("duration_s is NaN: refused before the wire")
        hold = min(max(hold, 0.0), self.limits.max_command_duration)
        clamped = self.limits.clamp(twist)
        # Tapped before the backend call: a simulated arm runs the whole hold inside it.
        self.tap.arm_command(self.tap.now_ns(), "ee_twist", twist=clamped, frame=frame, duration_s=hold)
        return self._set_ee_twist(clamped, frame, hold)

    def stop(self) -> None:
        """Zero velocity now. Safe from any thread and when closed."""
        if self.is_open:
            self.tap.arm_command(self.tap.now_ns(), "stop")
            self._stop()

    def ee_pose(self) -> Pose3D:
        """The tool centre point in the arm base frame."""
        self._require_open()
        return self._ee_pose()

    def joint_currents(self, max_age_s: float | None = None) -> JointCurrents:
        """The newest joint-current sample; raises `StaleDataError` if older than `max_age_s`."""
        self._require_open()
        return self._joint_currents(max_age_s)

    def open_gripper(self) -> None:
        self.set_gripper(1.0)

    def close_gripper(self) -> None:
        self.set_gripper(0.0)

    def set_gripper(self, opening: float) -> None:
        """0.0 closed .. 1.0 fully open."""
        self._require_open()
        opening = min(1.0, max(0.0, opening))
        self.tap.arm_command(self.tap.now_ns(), "gripper", opening=opening)
        self._set_gripper(opening)

    def _on_currents(self, sample: JointCurrents) -> None:
        """Backends call this for every current sample, from whichever thread receives it."""
        self.tap.joint_currents(sample)  # first: the recorder keeps the sample that trips, too
        self.safety.check(sample)

    @abstractmethod
    def _set_ee_twist(self, twist: Twist3D, frame: Frame, duration_s: float) -> Twist3D: ...

    @abstractmethod
    def _stop(self) -> None: ...

    @abstractmethod
    def _ee_pose(self) -> Pose3D: ...

    @abstractmethod
    def _joint_currents(self, max_age_s: float | None) -> JointCurrents: ...

    @abstractmethod
    def _set_gripper(self, opening: float) -> None: ...


__all__ = ["ZERO_TWIST_3D", "Arm", "ArmLimits", "Frame"]
