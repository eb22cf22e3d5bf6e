"""The simulated devices behave as their interfaces promise, in simulated time."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np
import pytest

from agent.errors import ConfigError, SafetyTripError, StaleDataError
from agent.primitives.executor import PrimitiveExecutor
from agent.robot import Robot, RobotRequest, load_robot_factory, robot_backends
from agent.safety import JointCurrents
from agent.types import BodyTwist, Twist3D
from harness.backend import SimBase, SimCamera, SimRobotOptions, open_sim_robot, sim_backend, world_of
from harness.odometry_sim import SimulatedVisualOdometry
from harness.render import LABELS

pytestmark = pytest.mark.sim


def test_the_sim_backend_is_found_through_the_entry_point() -> None:
    assert load_robot_factory("sim") is sim_backend


def test_every_backend_takes_one_request() -> None:
    for name in robot_backends():
        (parameter,) = inspect.signature(load_robot_factory(name)).parameters.values()
        assert parameter.annotation in (RobotRequest, "RobotRequest")


def test_the_sim_backend_builds_the_requested_object_at_the_requested_seed() -> None:
    robot = sim_backend(RobotRequest(object_id="D1", seed=4))
    again = open_sim_robot(object_id="D1", seed=4)
    assert world_of(robot).spec == world_of(again).spec
    assert world_of(robot).base_pose == world_of(again).base_pose


def test_the_sim_backend_does_not_read_a_hardware_file_and_says_so(caplog: pytest.LogCaptureFixture) -> None:
    robot = sim_backend(RobotRequest(object_id="D1", seed=0, hardware_config=Path("no/such/hardware.toml")))
    assert robot.sim is not None
    assert "the hardware file no/such/hardware.toml is not used" in caplog.text


def test_a_request_without_an_object_or_with_a_negative_seed_is_refused() -> None:
    with pytest.raises(ConfigError, match="object_id is empty"):
        RobotRequest(object_id="", seed=0)
    with pytest.raises(ConfigError, match="seed = -1"):
        RobotRequest(object_id="D1", seed=-1)


def test_sleep_advances_simulated_time_by_whole_physics_steps(sim_robot: Robot) -> None:
    start = sim_robot.clock.now_ns()
    sim_robot.clock.sleep(0.5)
    assert sim_robot.clock.now_ns() - start == 500_000_000


def test_base_follows_the_commanded_twist_and_reports_wheel_odometry(sim_robot: Robot) -> None:
    base = sim_robot.base
    assert isinstance(base, SimBase)
    before = base.true_pose()
    for _ in range(20):
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        sim_robot.clock.sleep(0.05)
    moved = base.true_pose().relative_to(before)
    assert moved.x == pytest.approx(0.2 * 1.0 - 0.5 * 0.2**2 / 1.0, abs=0.01)  # ramp at 1 m/s² then cruise
    odom = base.wheel_odometry().pose
    assert odom.x == pytest.approx(moved.x, abs=1e-6)
    assert base.true_twist().vx == pytest.approx(0.2, abs=1e-6)


def test_base_stops_by_itself_when_the_command_is_not_refreshed(sim_robot: Robot) -> None:
    sim_robot.base.set_twist(BodyTwist(0.2, 0.0, 0.0))
    sim_robot.clock.sleep(1.5)
    assert isinstance(sim_robot.base, SimBase)
    assert sim_robot.base.true_twist().is_zero()


def test_base_drives_one_motion_mode_per_command_like_the_ranger(sim_robot: Robot) -> None:
    base = sim_robot.base
    assert isinstance(base, SimBase)
    sent = BodyTwist()
    for _ in range(20):
        sent = base.set_twist(BodyTwist(0.1, 0.1, 0.5))  # crab mode: the yaw rate is dropped
        sim_robot.clock.sleep(0.05)
    assert sent == BodyTwist(0.1, 0.1, 0.0)
    assert base.true_twist().wz == 0.0
    assert base.true_twist().vy == pytest.approx(0.1, abs=1e-6)


def test_the_grasp_squares_a_turned_base_to_the_door(sim_robot: Robot) -> None:
    assert sim_robot.sim is not None
    assert isinstance(sim_robot.base, SimBase)
    for _ in range(10):  # turn 0.2 rad away from the door and step aside
        sim_robot.base.set_twist(BodyTwist(0.0, 0.0, 0.4))
        sim_robot.clock.sleep(0.05)
    for _ in range(10):
        sim_robot.base.set_twist(BodyTwist(0.0, 0.1, 0.0))
        sim_robot.clock.sleep(0.05)
    target = sim_robot.sim.privileged_grasp_target()
    executor = PrimitiveExecutor()
    assert executor.grasp(sim_robot, target, (0.0, 0.0, 0.0))
    after = sim_robot.sim.privileged_grasp_target()
    assert after.n_base[0] < -0.999  # the door's normal points straight back at the base
    assert abs(after.n_base[1]) < 0.02


class _ScaleError:
    def measure(self, true_twist: BodyTwist, dt_s: float) -> BodyTwist:
        return BodyTwist(true_twist.vx * 1.1, true_twist.vy, true_twist.wz)


def test_wheel_odometry_integrates_the_error_model() -> None:
    with open_sim_robot(object_id="train-C1", seed=0, wheel_error=_ScaleError()) as robot:
        base = robot.base
        assert isinstance(base, SimBase)
        start = base.true_pose()
        for _ in range(20):
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            robot.clock.sleep(0.05)
        travelled = base.true_pose().relative_to(start).x
        assert base.wheel_odometry().pose.x == pytest.approx(1.1 * travelled, rel=1e-3)


def test_arm_moves_the_hook_at_the_commanded_end_effector_velocity(sim_robot: Robot) -> None:
    before = sim_robot.arm.ee_pose()
    for _ in range(10):
        sim_robot.arm.set_ee_twist(Twist3D(0.05, 0.0, 0.0), duration_s=0.1)
        sim_robot.clock.sleep(0.05)
    after = sim_robot.arm.ee_pose()
    assert after.x - before.x == pytest.approx(0.025, abs=0.005)
    assert abs(after.y - before.y) < 0.002
    assert abs(after.z - before.z) < 0.002


def test_arm_reports_currents_to_the_safety_monitor_every_step(sim_robot: Robot) -> None:
    seen: list[JointCurrents] = []
    monitor = sim_robot.safety
    original = monitor.check
    monitor.check = lambda sample: (seen.append(sample), original(sample))[1]  # type: ignore[method-assign]
    sim_robot.clock.sleep(0.1)
    assert len(seen) == 12  # 120 Hz
    assert len(seen[-1].amps) == 6


def test_a_current_over_threshold_stops_base_and_arm_and_refuses_motion(sim_robot: Robot) -> None:
    sim_robot.base.set_twist(BodyTwist(0.2, 0.0, 0.0))
    sim_robot.safety.check(JointCurrents(sim_robot.clock.now_ns(), (0.0, 0.0, 0.0, 0.0, 0.0, 99.0)))
    assert sim_robot.safety.tripped
    sim_robot.clock.sleep(0.5)
    assert isinstance(sim_robot.base, SimBase)
    assert sim_robot.base.true_twist().is_zero()
    with pytest.raises(SafetyTripError):
        sim_robot.arm.set_ee_twist(Twist3D(0.05, 0.0, 0.0))


def test_camera_gives_rgb_metric_depth_and_labels_with_d435_intrinsics(sim_robot: Robot) -> None:
    frame = sim_robot.camera.read()
    assert frame.rgb.shape == (128, 128, 3)
    assert frame.rgb.dtype == np.uint8
    assert frame.depth_m.shape == (128, 128)
    assert frame.depth_m.dtype == np.float32
    k = frame.intrinsics
    assert math.degrees(2 * math.atan(k.width / 2 / k.fx)) == pytest.approx(69.0)
    valid = frame.depth_m[frame.depth_m > 0]
    assert 0.3 < float(np.median(valid)) < 5.0
    assert isinstance(sim_robot.camera, SimCamera)
    labels = set(np.unique(sim_robot.camera.segmentation()).tolist())
    assert {LABELS["leaf"], LABELS["handle"]} <= labels


def test_labels_for_gives_the_labels_of_the_newest_frame_only(sim_robot: Robot) -> None:
    camera = sim_robot.camera
    assert isinstance(camera, SimCamera)
    older = camera.read()
    newest = camera.read()
    labels = camera.labels_for(newest)
    assert labels.shape == newest.depth_m.shape
    assert {LABELS["leaf"], LABELS["handle"]} <= set(np.unique(labels).tolist())
    with pytest.raises(StaleDataError):
        camera.labels_for(older)


def test_camera_names_the_bodies_and_links_behind_the_labels(sim_robot: Robot) -> None:
    camera = sim_robot.camera
    assert isinstance(camera, SimCamera)
    assert camera.body_ids["object"] == camera.world.obj
    assert camera.link_ids == {"leaf": 0, "handle": 1}


def test_the_sim_robot_carries_a_simulated_t265_following_the_base() -> None:
    with open_sim_robot(object_id="train-D1", seed=0) as robot:
        vo = robot.visual_odometry
        assert isinstance(vo, SimulatedVisualOdometry)
        first = vo.latest()
        robot.base.set_twist(BodyTwist(vx=-0.2))
        for _ in range(10):  # keep the command fresh past the base's watchdog
            robot.clock.sleep(0.1)
            robot.base.set_twist(BodyTwist(vx=-0.2))
        moved = vo.latest()
    assert moved.stamp_ns > first.stamp_ns
    assert moved.pose.x - first.pose.x == pytest.approx(-0.2, abs=0.05)  # the VO frame starts at the base


def test_the_simulated_t265_can_be_left_off() -> None:
    options = SimRobotOptions(visual_odometry=False)
    with open_sim_robot(object_id="train-D1", seed=0, options=options) as robot:
        assert robot.visual_odometry is None


def test_read_latest_reuses_a_fresh_frame_and_renders_a_stale_one(sim_robot: Robot) -> None:
    first = sim_robot.camera.read_latest(max_age_s=0.1)
    assert sim_robot.camera.read_latest(max_age_s=0.1).seq == first.seq
    sim_robot.clock.sleep(0.1)
    assert sim_robot.camera.read_latest(max_age_s=0.1).seq == first.seq + 1


def test_privileged_grasp_target_is_marked_and_points_at_the_handle(sim_robot: Robot) -> None:
    assert sim_robot.sim is not None
    target = sim_robot.sim.privileged_grasp_target()
    assert target.source == "privileged"
    assert 0.8 < target.p_base[0] < 1.1  # the base starts about 0.95 m before the handle
    assert target.n_base[0] < -0.99  # the door faces the robot
