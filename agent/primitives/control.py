"""The 9-D control vector of the constrained primitives and the pure map from (C, c) onto it.

Frames (what every component means, on the robot and in simulation):
- `v_x, v_y, v_z` (m/s): end-effector linear velocity in the arm base frame, whose axes are parallel
  to the mobile base frame (x forward, y left, z up);
- `v_yaw` (rad/s): rotation about the tool's approach axis (the hook's z-axis, pointing into the door
  once the grasp has aligned it); positive is right-handed about that axis, so clockwise as seen from
  the robot. `v_pitch` and `v_roll` are about the tool's y and x axes (unused by the three primitives);
- `V_x, V_y` (m/s), `V_omega` (rad/s): the base's body twist (x forward, y left, counter-clockwise).

system.md: Unlock = (0, 0, v_z, v_yaw, 0, ..., 0), Rotate = (0, 0, 0, v_yaw, 0, ..., 0),
Open = (0, ..., 0, V_x, 0, 0).
"""

from __future__ import annotations

from typing import NamedTuple

from agent.primitives.config import PrimitiveConfig
from agent.types import PrimitiveType


class ControlVector(NamedTuple):
    v_x: float = 0.0
    v_y: float = 0.0
    v_z: float = 0.0
    v_yaw: float = 0.0
    v_pitch: float = 0.0
    v_roll: float = 0.0
    V_x: float = 0.0
    V_y: float = 0.0
    V_omega: float = 0.0

    def arm_part(self) -> tuple[float, float, float, float, float, float]:
        return (self.v_x, self.v_y, self.v_z, self.v_yaw, self.v_pitch, self.v_roll)

    def moves_arm(self) -> bool:
        return any(self.arm_part())

    def moves_base(self) -> bool:
        return bool(self.V_x or self.V_y or self.V_omega)


def control_vector(kind: PrimitiveType, c: float, config: PrimitiveConfig) -> ControlVector:
    """The velocity command of primitive `kind` with parameter `c` in [-1, 1] (clipped).

    The sign of c picks the direction: clockwise (+) or counter-clockwise (-) for Unlock and Rotate,
    forward (+, push) or backward (-, pull) for Open. Unlock also presses down, as a lever needs,
    at a speed proportional to |c|.
    """
    c = max(-1.0, min(1.0, float(c)))
    if kind is PrimitiveType.UNLOCK:
        # v_z = -|c| * press_max, v_yaw = c * yaw_max
        return ControlVector(
            v_z=-abs(c) * config.unlock_max_press_speed, v_yaw=c * config.unlock_max_yaw_rate
        )
    if kind is PrimitiveType.ROTATE:
        return ControlVector(v_yaw=c * config.rotate_max_yaw_rate)  # v_yaw = c * yaw_max
    if kind is PrimitiveType.OPEN:
        return ControlVector(V_x=c * config.open_max_speed)  # V_x = c * speed_max
    raise ValueError(f"unknown primitive type {kind!r}")


def duration_s(kind: PrimitiveType, config: PrimitiveConfig) -> float:
    """How long primitive `kind` holds its command."""
    return {
        PrimitiveType.UNLOCK: config.unlock_duration_s,
        PrimitiveType.ROTATE: config.rotate_duration_s,
        PrimitiveType.OPEN: config.open_duration_s,
    }[kind]
