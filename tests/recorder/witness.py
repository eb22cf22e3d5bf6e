"""A tap that keeps what the devices and the loop handed out, to compare a bag with."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from agent.base.interface import WheelOdometry
from agent.camera.interface import RGBDFrame
from agent.safety import JointCurrents
from agent.taps import ArmCommandKind, Tap
from agent.types import BodyTwist, Twist3D


class Witness(Tap):
    def __init__(self) -> None:
        self.frames: dict[int, RGBDFrame] = {}  # by seq
        self.wheel_stamps: set[int] = set()
        self.currents: list[JointCurrents] = []
        self.base_commands: list[tuple[int, BodyTwist]] = []
        self.arm_commands: list[tuple[int, str, Twist3D | None]] = []
        self.events: list[tuple[int, str, dict[str, Any]]] = []
        self.recording = False

    def trial_started(self, **_: Any) -> None:
        self.recording = True

    def trial_ended(self, record: Any) -> tuple[str, ...]:
        self.recording = False
        return ()

    def camera_frame(self, frame: RGBDFrame) -> None:
        if self.recording:
            self.frames[frame.seq] = frame

    def wheel_odometry(self, odom: WheelOdometry) -> None:
        if self.recording:
            self.wheel_stamps.add(odom.stamp_ns)

    def joint_currents(self, sample: JointCurrents) -> None:
        if self.recording:
            self.currents.append(sample)

    def base_command(self, stamp_ns: int, twist: BodyTwist) -> None:
        if self.recording:
            self.base_commands.append((stamp_ns, twist))

    def arm_command(
        self, stamp_ns: int, kind: ArmCommandKind, *, twist: Twist3D | None = None, **_: Any
    ) -> None:
        if self.recording:
            self.arm_commands.append((stamp_ns, kind, twist))

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        if self.recording:
            self.events.append((stamp_ns, kind, dict(payload)))
