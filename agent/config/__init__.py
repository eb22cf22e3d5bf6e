"""The agent's configuration: one TOML file given explicitly with `--config`, typed and validated.

Defaults describe the embedded simulated robot, so an empty file (or none) runs the simulation.
Each subsystem owns its config dataclass beside its code; this module composes them, one table each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agent.config.loader import from_mapping, load_toml, to_mapping
from agent.console.config import ConsoleConfig
from agent.loop.config import LoopConfig
from agent.odometry.config import OdometryConfig
from agent.perception.service import GraspPerceptionConfig
from agent.policy.config import PolicyConfig, TrainerConfig
from agent.primitives.config import PrimitiveConfig
from agent.recorder.config import RecorderConfig
from agent.rewards.config import RewardConfig
from agent.teleop.config import TeleopConfig

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """Which robot backend to open: `sim` (the pybullet harness) or `hardware` (the real drivers)."""

    backend: str = "sim"
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed = {self.seed!r}: expected an integer in [0, 2**63)")


@dataclass(frozen=True, kw_only=True)
class GraspConfig:
    """The `[grasp]` table: where grasp targets come from. `privileged` is the simulator's object
    geometry (simulation only; every trial records the source), `perception` the camera pipeline
    (the `[perception]` segmenters, intrinsics and extrinsic from the file at `calibration_path`)."""

    source: Literal["perception", "privileged"] = "privileged"
    calibration_path: Path | None = None


@dataclass(frozen=True, kw_only=True)
class LoggingConfig:
    level: LogLevel = "INFO"


@dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """The root of the config file; every table in the file maps to one field here."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    primitives: PrimitiveConfig = field(default_factory=PrimitiveConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    adapt: LoopConfig = field(default_factory=LoopConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    perception: GraspPerceptionConfig = field(default_factory=GraspPerceptionConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    console: ConsoleConfig = field(default_factory=ConsoleConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)


def load_config(path: Path | None) -> AgentConfig:
    """Read and validate `path`; `None` gives the defaults (the simulated robot)."""
    if path is None:
        return AgentConfig()
    return from_mapping(AgentConfig, load_toml(path))


__all__ = [
    "AgentConfig",
    "GraspConfig",
    "LoggingConfig",
    "RobotConfig",
    "from_mapping",
    "load_config",
    "to_mapping",
]
