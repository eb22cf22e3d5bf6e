"""The simulated robot the experiments practise on: the `sim` entry point's robot with a simulated T265.

Resets need visual odometry as on the real robot (wheel drift alone soon fails the trial gate).
`open_sim_robot` carries a `SimulatedVisualOdometry` unless `SimRobotOptions.visual_odometry` is off;
`attach_visual_odometry` gives one, on the base's ground truth, to a robot built without it.
"""

from __future__ import annotations

import numpy as np

from agent.robot import Robot, RobotRequest, open_backend
from harness.backend import SimBase
from harness.odometry_sim import SimulatedVisualOdometry, VisualOdometryErrorParams


def open_practice_robot(object_id: str, seed: int, *, visual_odometry: bool = True) -> Robot:
    """An unopened simulated robot in front of `object_id`, through the `owmm.robots` entry point."""
    robot = open_backend("sim", RobotRequest(object_id=object_id, seed=seed))
    if visual_odometry and robot.visual_odometry is None:
        attach_visual_odometry(robot, seed)
    return robot


def attach_visual_odometry(robot: Robot, seed: int, params: VisualOdometryErrorParams | None = None) -> None:
    """Give an unopened simulated robot a T265-like pose source driven by its base's true motion."""
    base = robot.base
    if not isinstance(base, SimBase):
        raise TypeError("simulated visual odometry needs the pybullet base (harness.backend.SimBase)")
    if robot.is_open:
        raise RuntimeError("attach the visual odometry before opening the robot")

    def truth() -> tuple[int, object, object]:
        return base.world.now_ns(), base.true_pose(), base.true_twist()

    rng = np.random.default_rng([seed, 0x7265])
    robot.visual_odometry = SimulatedVisualOdometry(truth, params or VisualOdometryErrorParams(), rng)  # type: ignore[arg-type]
