"""The `hardware` robot backend: the real drivers (Ranger over CAN, xArm over TCP, cameras) in one `Robot`.

The same code runs on the robot and in CI, where the firmware shims answer on vcan0 and loopback TCP.
Registered as `hardware` in the `owmm.robots` entry-point group: `hardware_backend` reads the request's
hardware file and calls `open_hardware_robot`, which tests and benchmarks call with a config directly.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agent.arm.thresholds import DEFAULT_PATH as DEFAULT_THRESHOLDS_PATH
from agent.arm.thresholds import load_thresholds
from agent.arm.xarm import XArm, XArmConfig
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.camera.interface import Camera
from agent.camera.realsense import RealSenseCamera, RealSenseConfig
from agent.camera.replay import ReplayCamera, ReplayConfig
from agent.clock import Clock, WallClock
from agent.config.loader import from_mapping, load_toml
from agent.errors import ConfigError
from agent.odometry.interface import PoseSource
from agent.odometry.replay import ReplayPoseSource
from agent.odometry.t265 import T265Config, T265PoseSource
from agent.robot import Robot, RobotRequest
from agent.safety import SafetyMonitor

log = logging.getLogger(__name__)

CameraBackend = Literal["realsense", "replay"]
VisualOdometryBackend = Literal["t265", "replay", "none"]


@dataclass(frozen=True, kw_only=True)
class CameraSelection:
    """Which RGB-D camera: the D435 (`realsense`) or a recording (`replay`, which needs `[camera.replay]`)."""

    backend: CameraBackend = "realsense"
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    replay: ReplayConfig | None = None

    def __post_init__(self) -> None:
        if self.backend == "replay" and self.replay is None:
            raise ValueError("backend = 'replay' needs a [camera.replay] table with its path")


@dataclass(frozen=True, kw_only=True)
class PoseReplayConfig:
    """A recorded visual-odometry stream (JSON lines, see `agent.odometry.replay`)."""

    path: Path


@dataclass(frozen=True, kw_only=True)
class VisualOdometrySelection:
    """Which visual odometry: the T265, a recording (`replay`, needs `[visual_odometry.replay]`) or none."""

    backend: VisualOdometryBackend = "t265"
    t265: T265Config = field(default_factory=T265Config)
    replay: PoseReplayConfig | None = None

    def __post_init__(self) -> None:
        if self.backend == "replay" and self.replay is None:
            raise ValueError("backend = 'replay' needs a [visual_odometry.replay] table with its path")


@dataclass(frozen=True, kw_only=True)
class HardwareConfig:
    """Everything `open_hardware_robot` needs; each table is the driver's own config dataclass.

    Relative paths are taken as they are (relative to the working directory) unless the config came
    through `load_hardware_config`, which resolves them against the config file's folder.
    """

    base: RangerConfig = field(default_factory=RangerConfig)
    arm: XArmConfig = field(default_factory=XArmConfig)
    camera: CameraSelection = field(default_factory=CameraSelection)
    visual_odometry: VisualOdometrySelection = field(default_factory=VisualOdometrySelection)
    current_thresholds: Path = DEFAULT_THRESHOLDS_PATH

    def resolved(self, relative_to: Path) -> HardwareConfig:
        """A copy whose relative paths (thresholds, replays, device locks) are taken relative to
        `relative_to`."""

        def absolute(path: Path) -> Path:
            return path if path.is_absolute() else (relative_to / path).resolve()

        camera = self.camera
        if camera.replay is not None:
            camera = dataclasses.replace(
                camera, replay=dataclasses.replace(camera.replay, path=absolute(camera.replay.path))
            )
        vo = self.visual_odometry
        if vo.replay is not None:
            vo = dataclasses.replace(vo, replay=PoseReplayConfig(path=absolute(vo.replay.path)))
        base, arm = self.base, self.arm
        if base.lock_dir is not None:
            base = dataclasses.replace(base, lock_dir=absolute(base.lock_dir))
        if arm.lock_dir is not None:
            arm = dataclasses.replace(arm, lock_dir=absolute(arm.lock_dir))
        return dataclasses.replace(
            self,
            base=base,
            arm=arm,
            camera=camera,
            visual_odometry=vo,
            current_thresholds=absolute(self.current_thresholds),
        )


def load_hardware_config(path: Path) -> HardwareConfig:
    """Read a hardware TOML file strictly (`ConfigError` names a wrong key); paths relative to its folder."""
    return from_mapping(HardwareConfig, load_toml(path)).resolved(path.resolve().parent)


def _camera(selection: CameraSelection, clock: Clock) -> Camera:
    if selection.backend == "replay":
        assert selection.replay is not None  # checked in CameraSelection.__post_init__
        return ReplayCamera(selection.replay, clock=clock)
    return RealSenseCamera(selection.realsense, clock=clock)


def _visual_odometry(selection: VisualOdometrySelection, clock: Clock) -> PoseSource | None:
    if selection.backend == "none":
        return None
    if selection.backend == "replay":
        assert selection.replay is not None  # checked in VisualOdometrySelection.__post_init__
        return ReplayPoseSource(selection.replay.path, clock)
    return T265PoseSource(selection.t265, clock)


def hardware_backend(request: RobotRequest) -> Robot:
    """The `hardware` entry of `owmm.robots`: the real robot from `request.hardware_config`.

    The object and the seed mean nothing to real hardware (it has the one object in front of it), so
    they are not read.
    """
    if request.hardware_config is None:
        raise ConfigError("robot.backend = 'hardware' needs --hardware-config (the hardware TOML file)")
    return open_hardware_robot(load_hardware_config(request.hardware_config))


def open_hardware_robot(config: HardwareConfig, *, clock: Clock | None = None) -> Robot:
    """The (unopened) real robot: one `SafetyMonitor` from the thresholds file shared by base and arm.

    A thresholds file whose source says PLACEHOLDER (the repository's, derived from the xArm mock) is a
    `ConfigError`: the service does not start on limits that were never measured on the arm.

    Both drivers register their `stop` with the monitor, so a current trip seen on the arm's report
    thread stops the arm and makes the base stream zeros. `clock` defaults to the wall clock (the
    drivers' threads run in real time; a simulated clock makes no sense against real firmware).
    """
    if not isinstance(config, HardwareConfig):
        raise ConfigError(f"open_hardware_robot: expected a HardwareConfig, got {type(config).__name__}")
    thresholds = load_thresholds(config.current_thresholds)
    if thresholds.is_placeholder:
        # Limits from the mock's current model would trip every real motion, or, worse, none.
        raise ConfigError(
            f"{config.current_thresholds}: placeholder current thresholds ({thresholds.source!r}); "
            "record the arm's own with `owmm arm record-currents`, derive them with "
            "`python -m calibration.currents`, and name the file as current_thresholds in the hardware config"
        )
    clock = clock or WallClock()
    safety = SafetyMonitor(thresholds.thresholds_a)
    base = RangerBase(config.base, clock=clock, safety=safety)
    arm = XArm(config.arm, safety=safety, clock=clock)
    camera = _camera(config.camera, clock)
    visual_odometry = _visual_odometry(config.visual_odometry, clock)
    log.info(
        "hardware robot: base on %s:%s, xArm at %s, camera %s, visual odometry %s",
        config.base.interface,
        config.base.channel,
        config.arm.ip,
        config.camera.backend,
        config.visual_odometry.backend,
    )
    return Robot(
        clock=clock, safety=safety, base=base, arm=arm, camera=camera, visual_odometry=visual_odometry
    )


__all__ = [
    "CameraSelection",
    "HardwareConfig",
    "PoseReplayConfig",
    "VisualOdometrySelection",
    "hardware_backend",
    "load_hardware_config",
    "open_hardware_robot",
]
