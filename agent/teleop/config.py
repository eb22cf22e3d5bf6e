"""Typed configuration of teleoperated demonstrations (`[teleop]`): the input device and the step sizes."""

from __future__ import annotations

from dataclasses import dataclass

from agent.ranges import bounded, check_ranges, positive
from agent.types import PrimitiveType

_UNIT = "a component of the policy's normalised action lies in [-1, 1]"


@dataclass(frozen=True, kw_only=True)
class TeleopConfig:
    """The operator's device and how far one press moves a value.

    `device` is the evdev node of the gamepad or keyboard (`/dev/input/by-id/...-event-joystick`), read
    by the reward button's device layer (agent/rewards/button.py). `grasp_step` and `param_step` are
    one press in the normalised action space ([-1, 1]; g is scaled to metres by
    `[primitives] grasp_offset_scale`, c by each primitive's maximum speed). `default_unlock`,
    `default_rotate` and `default_open` are where c_i starts when the operator picks that type (a pull,
    most doors' and drawers' way). `preview_speed` is the fraction of the primitives' speeds a preview
    runs at; each hold is stretched by its inverse, so a preview moves as far as the trial would.
    """

    device: str = ""
    grab: bool = True  # exclusive access, so presses do not also reach a desktop
    grasp_step: float = positive(0.05, 0.5, "", _UNIT)
    param_step: float = positive(0.05, 0.5, "", _UNIT)
    default_unlock: float = bounded(0.5, -1.0, 1.0, "", _UNIT)
    default_rotate: float = bounded(0.5, -1.0, 1.0, "", _UNIT)
    default_open: float = bounded(-0.5, -1.0, 1.0, "", _UNIT)
    # Below a fifth a default 2 s hold becomes 10 s, the longest a primitive may last.
    preview_speed: float = bounded(0.5, 0.2, 1.0, "", "a fraction of the primitives' own speeds")
    grasp_target_attempts: int = 3  # fresh frames perception gets for the handle at a demo's start

    def __post_init__(self) -> None:
        check_ranges(self)
        if not 1 <= self.grasp_target_attempts <= 20:
            raise ValueError(f"grasp_target_attempts = {self.grasp_target_attempts!r}: expected 1 to 20")

    def default_param(self, kind: PrimitiveType) -> float:
        """c_i when the operator first picks type `kind`."""
        return {
            PrimitiveType.UNLOCK: self.default_unlock,
            PrimitiveType.ROTATE: self.default_rotate,
            PrimitiveType.OPEN: self.default_open,
        }[kind]
