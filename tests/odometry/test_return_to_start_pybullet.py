"""Return to start in the pybullet world: SimBase with the wheel error model, the simulated T265, fused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.odometry.ekf import FusionConfig, OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.modes import MotionMode
from agent.odometry.return_to_start import ResetConfig, ReturnToStart, TrialStartBounds, perturbed_goal
from agent.types import BodyTwist, Pose2D
from harness import backend, odometry_sim  # plain imports: pybullet is in the test extra, never skip

pytestmark = pytest.mark.sim


def test_fused_reset_in_the_pybullet_world_returns_to_the_perturbed_start() -> None:
    streams = np.random.SeedSequence(11).spawn(2)
    wheel = odometry_sim.WheelErrorModel(odometry_sim.WheelErrorParams(), np.random.default_rng(streams[0]))
    robot = backend.open_sim_robot(object_id="A1", seed=0, wheel_error=wheel)
    with robot:
        base, clock = robot.base, robot.clock
        # let the arm settle and clear any trip latched meanwhile (as harness/expert.py does): an
        # earlier world latched one at start-up, and this test is about the base
        clock.sleep(0.5)
        robot.safety.reset()

        def truth() -> tuple[int, Pose2D, BodyTwist]:
            return clock.now_ns(), base.true_pose(), base.true_twist()

        vo_params = odometry_sim.VisualOdometryErrorParams(dropout_rate_per_s=0.0)
        with odometry_sim.SimulatedVisualOdometry(truth, vo_params, np.random.default_rng(streams[1])) as vo:
            odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=vo)
            controller = ReturnToStart(base, odometry, clock, ResetConfig())
            true_start = base.true_pose()
            start = odometry.poll()
            # back away from the door slowly and turn, as after an opening attempt
            for _ in range(100):
                base.set_twist(BodyTwist(-0.05, 0.0, 0.0))
                clock.sleep(0.02)
                odometry.poll(MotionMode.ACKERMANN)
            controller.drive_to(start.pose.compose(Pose2D(-0.1, 0.2, 0.8)))
            perturbation = Pose2D(0.03, -0.02, 0.05)
            result = controller.reset(perturbed_goal(start.pose, perturbation), TrialStartBounds())
    true_error = base.true_pose().relative_to(perturbed_goal(true_start, perturbation))
    assert result.position_error <= ResetConfig().position_tolerance
    assert math.hypot(true_error.x, true_error.y) < 0.05
    assert abs(true_error.yaw) < math.radians(3.0)
