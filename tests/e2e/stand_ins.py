"""What a CI machine cannot supply to a loop on the shims, replaced visibly: a fixed grasp target in front
of the mock arm (no door to perceive), a fixed reward, and the operator's presses as a recorded stream.
Shared by the full-trial tests and the stop runner; light to import (no torch), for the runner's sake."""

from __future__ import annotations

import time
from collections.abc import Sequence

from agent.camera.interface import RGBDFrame
from agent.rewards.button import EV_KEY, KEY_PRESS, EventReader, InputEvent, key_code
from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource
from agent.robot import Robot
from agent.types import GraspTarget, Vec3

# 6 cm ahead of the mock arm's power-on tool point (0.39, 0, 0.41 m in the arm frame), through the
# default arm mount (0.20, 0, 0.55 m): the base is already aligned and the reach is short.
GRASP = GraspTarget(p_base=(0.65, 0.0, 0.956), n_base=(-1.0, 0.0, 0.0), source="fixed-test-target")


class FixedGraspTarget:
    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GRASP

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GRASP  # the shims have no door: the close re-grasps where the trial grasped

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        return GRASP.p_base  # as open_grasp_target: the handle is where the trial grasped it


class FixedReward(RewardSource):
    name = "fixed-test-reward"

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        if request.question == "closed":  # the shims have no door: it never opened
            return RewardOutcome(value=1, source=self.name, reason="the shims' door is always closed")
        return RewardOutcome(value=0, source=self.name, reason="the e2e test's fixed reward")


class OperatorPresses(EventReader):
    """The operator's presenter, as a recorded press stream: each reward window gets the next key of
    `keys` (evdev names), pressed and released as the kernel reports it, stamped when the window reads."""

    def __init__(self, keys: Sequence[str]) -> None:
        self.keys = list(keys)
        self.window_ns: list[int] = []  # when each window opened (monotonic, the xArm mock's clock too)

    def _open(self) -> None:
        pass

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def drain(self) -> int:
        self.window_ns.append(time.monotonic_ns())
        return 0

    def read(self, timeout_s: float) -> list[InputEvent]:
        if not self.keys:
            time.sleep(min(timeout_s, 0.01))
            return []
        code, now = key_code(self.keys.pop(0)), time.monotonic_ns()
        sec, usec = divmod(now // 1000, 1_000_000)
        press = InputEvent(sec, usec, EV_KEY, code, KEY_PRESS)
        return [press, InputEvent(sec, usec, EV_KEY, code, 0)]
