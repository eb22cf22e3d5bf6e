"""The simulated arm's joint servo stays stable in folded poses: currents at rest are the pose's own."""

from __future__ import annotations

import numpy as np
import pytest

from agent.primitives import PrimitiveExecutor
from agent.types import GraspTarget
from harness.backend import DEFAULT_CURRENT_THRESHOLDS_A, open_sim_robot, world_of
from harness.world import servo_gain_scale

pytestmark = pytest.mark.sim

# A wrong blob low in front of the base (what perception once took for a low drawer's handle): reaching
# for it folds the arm with its elbow at the joint limit, where the servo chattered at full torque.
LOW_TARGET = GraspTarget((1.10, 0.35, 0.093), (-0.998, 0.061, -0.002), "perception")
LOW_OFFSET = (-0.283, 0.584, -0.356)


def test_a_stiff_light_joint_has_its_gains_scaled_to_the_bound() -> None:
    # One joint, m = 1 kg m², Kp = 1000, Kd = 300, dt = 0.01: a = 3, b = 0.1, a + b/2 = 3.05.
    scale = servo_gain_scale(np.eye(1), [1000.0], [300.0], 0.01, 1.5)
    assert scale == pytest.approx(1.5 / 3.05)
    assert servo_gain_scale(np.eye(1), [10.0], [30.0], 0.01, 1.5) == 1.0


def test_the_scale_follows_the_stiffest_mode_not_the_diagonal() -> None:
    # Two joints whose links nearly cancel: each diagonal inertia is 1, the anti-phase mode's is 0.05.
    mass = np.array([[1.0, 0.95], [0.95, 1.0]])
    per_joint = 20.0 * 0.01 / 1.0  # what a diagonal check would see: 0.2, far below the bound
    assert per_joint < 1.5
    assert servo_gain_scale(mass, [0.0, 0.0], [20.0, 20.0], 0.01, 1.5) < 1.0


def test_a_folded_arm_at_rest_draws_no_trip_and_backs_off_to_its_ready_pose() -> None:
    executor = PrimitiveExecutor()
    with open_sim_robot(object_id="train-D1", seed=0) as robot:
        world = world_of(robot)
        executor.grasp(robot, LOW_TARGET, LOW_OFFSET)
        robot.clock.sleep(1.0)
        assert not robot.safety.tripped, robot.safety.event
        assert all(
            abs(a) < limit for a, limit in zip(world.last_currents, DEFAULT_CURRENT_THRESHOLDS_A, strict=True)
        )
        executor.release(robot)
        assert not robot.safety.tripped, robot.safety.event
        hook = np.asarray(executor.hook_in_base(robot))
    ready = np.asarray(executor.config.ready_position) + np.asarray(executor.config.arm_mount[:3])
    assert float(np.linalg.norm(hook - ready)) < 0.02
