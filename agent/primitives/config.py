"""Typed configuration of the primitive layer (speeds, hold durations, grasp geometry), SI units."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class PrimitiveConfig:
    """Every number the primitives use. A parameter c in [-1, 1] is scaled by the matching maximum.

    `arm_mount` is the arm base frame in the mobile base frame (x, y, z in m, yaw in rad).
    `grasp_offset_scale` maps g in [-1, 1]^3 to metres in the door frame (x into the door, y along it
    to the robot's left, z up). `standoff` is the distance along the heading from the base centre to the
    grasp point once the base is aligned.
    """

    unlock_max_yaw_rate: float = 0.8  # rad/s
    unlock_max_press_speed: float = 0.0  # m/s, downward while unlocking a lever
    unlock_duration_s: float = 1.0
    rotate_max_yaw_rate: float = 1.0  # rad/s
    rotate_duration_s: float = 1.2
    open_max_speed: float = 0.25  # m/s of the base along its heading
    open_duration_s: float = 2.0
    control_period_s: float = 0.05  # how often a held command is refreshed
    grasp_offset_scale: tuple[float, float, float] = (0.03, 0.08, 0.04)
    standoff: float = 0.65
    pregrasp_distance: float = 0.08  # m before the handle along the approach
    arm_mount: tuple[float, float, float, float] = (0.20, 0.0, 0.55, 0.0)
    base_speed: float = 0.3  # m/s while aligning
    base_turn_rate: float = 0.6  # rad/s while aligning
    base_gain: float = 2.0  # 1/s, proportional gain of the alignment servo
    base_tolerance: float = 0.01  # m (and rad) at which the alignment is done
    base_timeout_s: float = 5.0
    arm_speed: float = 0.2  # m/s while reaching
    arm_turn_rate: float = 1.0  # rad/s while reaching
    arm_gain: float = 4.0  # 1/s
    arm_tolerance: float = 0.003  # m (and 0.01 rad) at which a reach is done
    arm_timeout_s: float = 4.0
    grasp_settle_s: float = 0.2
    retract_distance: float = 0.12  # m backed off along the approach after opening the hook
    ready_position: tuple[float, float, float] = (0.47, 0.0, 0.35)  # hook in the arm frame after release

    def __post_init__(self) -> None:
        for name in (
            "unlock_max_yaw_rate",
            "unlock_duration_s",
            "rotate_max_yaw_rate",
            "rotate_duration_s",
            "open_max_speed",
            "open_duration_s",
            "control_period_s",
            "standoff",
            "base_speed",
            "base_turn_rate",
            "base_gain",
            "base_tolerance",
            "base_timeout_s",
            "arm_speed",
            "arm_turn_rate",
            "arm_gain",
            "arm_tolerance",
            "arm_timeout_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive number")
        for name in ("unlock_max_press_speed", "pregrasp_distance", "grasp_settle_s", "retract_distance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r}: expected a number >= 0")
        if len(self.grasp_offset_scale) != 3 or any(s < 0.0 for s in self.grasp_offset_scale):
            raise ValueError(f"grasp_offset_scale = {self.grasp_offset_scale!r}: expected 3 numbers >= 0")
