"""The hardware backend's config and factory, without devices: strict loading, path resolution, wiring."""

from __future__ import annotations

import tomllib
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from agent.arm.xarm import XArm
from agent.base.ranger_driver import RangerBase
from agent.camera.realsense import RealSenseCamera
from agent.camera.replay import ReplayCamera
from agent.config.loader import from_mapping, load_toml, to_mapping
from agent.errors import ClosedError, ConfigError
from agent.hardware import HardwareConfig, hardware_backend, load_hardware_config, open_hardware_robot
from agent.odometry.replay import ReplayPoseSource
from agent.odometry.t265 import T265PoseSource
from agent.robot import RobotRequest
from agent.types import BodyTwist

pytestmark = pytest.mark.unit

E2E_CONFIG = Path(__file__).resolve().parent / "hardware_shims.toml"
REPO = Path(__file__).resolve().parents[2]
# The real robot's defaults with measured-looking thresholds (the repository's own are placeholders).
MEASURED = HardwareConfig(current_thresholds=E2E_CONFIG.parent / "current_thresholds.toml")


def test_the_e2e_config_file_loads_and_resolves_paths_against_its_folder() -> None:
    config = load_hardware_config(E2E_CONFIG)
    assert config.base.channel == "vcan0"
    assert config.camera.backend == "replay"
    assert config.camera.replay is not None
    assert config.camera.replay.path == REPO / "harness" / "fixtures" / "door_d435"
    assert config.visual_odometry.replay is not None
    assert config.visual_odometry.replay.path == REPO / "harness" / "fixtures" / "t265_standstill.jsonl"
    assert config.current_thresholds == E2E_CONFIG.parent / "current_thresholds.toml"


def test_a_misspelt_key_names_the_dotted_key() -> None:
    data = load_toml(E2E_CONFIG)
    data["base"]["hold_tme"] = 0.5
    with pytest.raises(ConfigError, match=r"base\.hold_tme"):
        from_mapping(HardwareConfig, data)


def test_replay_camera_without_its_table_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"camera.replay"):
        from_mapping(HardwareConfig, {"camera": {"backend": "replay"}})


def test_an_unknown_camera_backend_names_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"camera\.backend = 'kinect'.*realsense"):
        from_mapping(HardwareConfig, {"camera": {"backend": "kinect"}})


def test_defaults_describe_the_real_robot() -> None:
    robot = open_hardware_robot(MEASURED)
    assert isinstance(robot.base, RangerBase)
    assert robot.base.config.interface == "socketcan"
    assert isinstance(robot.arm, XArm)
    assert isinstance(robot.camera, RealSenseCamera)
    assert isinstance(robot.visual_odometry, T265PoseSource)
    assert robot.safety.thresholds_a == (2.0, 3.0, 2.5, 2.0, 2.0, 2.0)


def test_the_repositorys_placeholder_thresholds_keep_the_real_robot_from_starting() -> None:
    assert "PLACEHOLDER" in load_toml(REPO / "calibration" / "current_thresholds.toml")["source"]
    with pytest.raises(ConfigError, match=r"current_thresholds\.toml: placeholder current thresholds"):
        open_hardware_robot(HardwareConfig())


def test_base_and_arm_share_one_safety_monitor_from_the_thresholds_file() -> None:
    robot = open_hardware_robot(load_hardware_config(E2E_CONFIG))
    assert robot.base.safety is robot.safety
    assert robot.arm.safety is robot.safety
    assert robot.safety.thresholds_a == (2.0, 3.0, 2.5, 2.0, 2.0, 2.0)
    assert isinstance(robot.camera, ReplayCamera)
    assert isinstance(robot.visual_odometry, ReplayPoseSource)


def test_both_drivers_hand_their_stop_to_the_shared_monitor() -> None:
    robot = open_hardware_robot(load_hardware_config(E2E_CONFIG))
    # A trip calls every registered hook (agent/safety.py); the e2e tier shows the effect on the shims.
    assert robot.safety._stop_hooks == [robot.base.stop, robot.arm.stop]


def test_the_hardware_backend_needs_a_hardware_file() -> None:
    with pytest.raises(ConfigError, match="needs --hardware-config"):
        hardware_backend(RobotRequest(object_id="door_0", seed=3))


def test_the_hardware_backend_opens_the_robot_its_file_describes() -> None:
    robot = hardware_backend(RobotRequest(object_id="door_0", seed=3, hardware_config=E2E_CONFIG))
    assert robot.sim is None
    assert isinstance(robot.camera, ReplayCamera)
    assert robot.safety.thresholds_a == (2.0, 3.0, 2.5, 2.0, 2.0, 2.0)


def test_the_entry_point_line_in_pyproject_resolves_to_the_request_factory() -> None:
    robots = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]["owmm.robots"]
    value = robots["hardware"]
    assert EntryPoint(name="hardware", value=value, group="owmm.robots").load() is hardware_backend


def test_an_unopened_robot_refuses_motion() -> None:
    robot = open_hardware_robot(MEASURED)
    with pytest.raises(ClosedError):
        robot.base.set_twist(BodyTwist(0.1, 0.0, 0.0))


def test_the_config_round_trips_through_a_mapping() -> None:
    config = load_hardware_config(E2E_CONFIG)
    assert from_mapping(HardwareConfig, to_mapping(config)) == config
