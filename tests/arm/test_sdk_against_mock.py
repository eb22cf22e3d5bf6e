"""The unmodified vendor SDK (`XArmAPI`) against the mock controller process: spec §5 calls and read-back."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from agent.arm.sdk import disconnect_quickly, xarm_api_class
from firmware_shims.xarm.kinematics import XArm6Kinematics
from tests.arm.conftest import MockProcess, wait_for

pytestmark = pytest.mark.e2e


def _connect(mock: MockProcess, report_type: str) -> Any:
    api_class = xarm_api_class()  # the SDK as shipped; only its stdout/logging/timeout are contained
    return api_class(mock.ip, is_radian=True, report_type=report_type, forbid_uds=True)


@pytest.fixture
def rich_api(mock: MockProcess) -> Iterator[Any]:
    api = _connect(mock, "rich")
    yield api
    disconnect_quickly(api)  # the SDK's own disconnect() waits about 1 s for its report thread


@pytest.fixture
def real_api(mock: MockProcess) -> Iterator[Any]:
    api = _connect(mock, "real")
    yield api
    disconnect_quickly(api)


def test_every_spec_section_5_call_returns_0(rich_api: Any) -> None:
    api = rich_api
    assert api.connected
    codes = {
        "motion_enable": api.motion_enable(True),
        "set_mode(5)": api.set_mode(5),
        "set_state(0)": api.set_state(0),
        "vc_set_cartesian_velocity": api.vc_set_cartesian_velocity([10, 0, 0, 0, 0, 0], duration=0.2),
        "get_position": api.get_position()[0],
        "get_servo_angle": api.get_servo_angle()[0],
        "get_joint_states": api.get_joint_states()[0],
        "get_joints_torque": api.get_joints_torque()[0],
        "set_collision_sensitivity": api.set_collision_sensitivity(3),
        "set_gripper_enable": api.set_gripper_enable(True),
        "set_gripper_position": api.set_gripper_position(400, wait=True),
        "get_gripper_position": api.get_gripper_position()[0],
        "set_mode(4)": api.set_mode(4),
        "set_state(0) again": api.set_state(0),
        "vc_set_joint_velocity": api.vc_set_joint_velocity([0.1, 0, 0, 0, 0, 0], duration=0.3),
        "set_position": api.set_position(300, 0, 300, math.pi, 0, 0, wait=True),
        "move_gohome": api.move_gohome(wait=True),
        "clean_error": api.clean_error(),
        "clean_warn": api.clean_warn(),
    }
    assert codes == dict.fromkeys(codes, 0)
    assert api.get_gripper_position()[1] == 400
    api.emergency_stop()
    assert api.state == 4


def test_move_gohome_returns_once_every_joint_reads_back_zero(rich_api: Any) -> None:
    api = rich_api
    assert [api.motion_enable(True), api.set_mode(0), api.set_state(0)] == [0, 0, 0]
    assert api.get_servo_angle()[1][:6] != pytest.approx([0.0] * 6, abs=0.1)  # it starts away from home
    assert api.move_gohome(speed=1.0, wait=True, timeout=60.0) == 0  # rad/s: 1.2 rad to go
    code, (positions, velocities, _) = api.get_joint_states()
    assert code == 0
    assert positions[:6] == pytest.approx([0.0] * 6, abs=1e-6)
    assert velocities[:6] == pytest.approx([0.0] * 6, abs=1e-6)
    assert api.get_state() == (0, 2)
    assert wait_for(lambda: api.angles[:6] == pytest.approx([0.0] * 6, abs=1e-6), 30.0)  # reports too


def test_cartesian_velocity_with_duration_moves_the_tcp_then_stops(rich_api: Any, mock: MockProcess) -> None:
    api = rich_api
    assert [api.motion_enable(True), api.set_mode(5), api.set_state(0)] == [0, 0, 0]
    x0 = api.get_position()[1][0]
    assert api.vc_set_cartesian_velocity([20, 0, 0, 0, 0, 0], duration=0.25) == 0
    assert wait_for(lambda: mock.status()["state"] == 2 and not mock.status()["moving"])
    dx_mm = api.get_position()[1][0] - x0
    assert dx_mm == pytest.approx(5.0, abs=0.6)  # 20 mm/s for 0.25 s, integrated at 100 Hz


def test_pose_read_back_is_the_fk_of_the_joint_read_back(rich_api: Any, mock: MockProcess) -> None:
    api = rich_api
    api.motion_enable(True)
    api.set_mode(5)
    api.set_state(0)
    api.vc_set_cartesian_velocity([0, 15, -10, 0, 0, 0.1], duration=0.2)
    assert wait_for(lambda: mock.status()["state"] == 2 and not mock.status()["moving"])  # both reads alike
    _, pose = api.get_position()
    _, angles = api.get_servo_angle()
    x, y, z, roll, pitch, yaw = XArm6Kinematics().pose(np.array(angles[:6]))
    assert pose[:3] == pytest.approx([x * 1e3, y * 1e3, z * 1e3], abs=1e-3)
    assert [math.cos(pose[3] - roll), math.cos(pose[4] - pitch), math.cos(pose[5] - yaw)] == pytest.approx(
        [1.0, 1.0, 1.0], abs=1e-6
    )


def test_rich_report_carries_the_mock_currents(rich_api: Any, mock: MockProcess) -> None:
    assert wait_for(lambda: any(rich_api.currents))
    expected = mock.status()["currents_a"]
    assert rich_api.currents[:6] == pytest.approx(expected, abs=1e-3)


def test_real_time_report_carries_currents_after_set_report_tau_or_i(
    real_api: Any, mock: MockProcess
) -> None:
    assert real_api.set_report_tau_or_i(1) == 0
    assert real_api.get_report_tau_or_i() == (0, 1)
    mock.control.call("spike", joint=3, amps=7.0, duration_s=1.0)
    assert wait_for(lambda: real_api.joints_torque[3] > 7.0)


def test_injected_error_makes_motion_calls_return_1_until_recovered(rich_api: Any, mock: MockProcess) -> None:
    api = rich_api
    api.motion_enable(True)
    api.set_mode(5)
    api.set_state(0)
    mock.control.call("inject_error", code=31)
    assert api.vc_set_cartesian_velocity([10, 0, 0, 0, 0, 0]) == 1
    assert api.get_err_warn_code() == (0, [31, 0])
    assert api.clean_error() == 0
    assert api.vc_set_cartesian_velocity([10, 0, 0, 0, 0, 0]) == 9  # not ready until enable + state 0
    assert [api.motion_enable(True), api.set_mode(5), api.set_state(0)] == [0, 0, 0]
    assert api.vc_set_cartesian_velocity([10, 0, 0, 0, 0, 0], duration=0.1) == 0
