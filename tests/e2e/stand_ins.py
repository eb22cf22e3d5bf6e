"""What a CI machine cannot supply to a loop on the shims, replaced visibly: a fixed grasp target in front
of the mock arm (no door to perceive) and a fixed reward. Shared by the full-trial test and the stop
runner; light to import (no torch), for the runner's sake."""

from __future__ import annotations

from agent.camera.interface import RGBDFrame
from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource
from agent.robot import Robot
from agent.types import GraspTarget

# 6 cm ahead of the mock arm's power-on tool point (0.39, 0, 0.41 m in the arm frame), through the
# default arm mount (0.20, 0, 0.55 m): the base is already aligned and the reach is short.
GRASP = GraspTarget(p_base=(0.65, 0.0, 0.956), n_base=(-1.0, 0.0, 0.0), source="fixed-test-target")


class FixedGraspTarget:
    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GRASP

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GRASP  # the shims have no door: the close re-grasps where the trial grasped


class FixedReward(RewardSource):
    name = "fixed-test-reward"

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        return RewardOutcome(value=0, source=self.name, reason="the e2e test's fixed reward")
