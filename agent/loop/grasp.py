"""The simulator's privileged grasp target, used until perception lands; marked "privileged"."""

from __future__ import annotations

from agent.camera.interface import RGBDFrame
from agent.errors import ConfigError
from agent.robot import Robot
from agent.types import GraspTarget


class PrivilegedGraspTargets:
    """Asks `robot.sim` for the handle point from object geometry (simulation only, clearly marked)."""

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        if robot.sim is None:
            raise ConfigError("privileged grasp targets need a simulated robot (robot.sim is None)")
        target = robot.sim.privileged_grasp_target()
        return target if target.source == "privileged" else target._replace(source="privileged")
