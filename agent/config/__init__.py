"""The agent's configuration: one TOML file given explicitly with `--config`, typed and validated.

Defaults describe the embedded simulated robot, so an empty file (or none) runs the simulation.
Each subsystem owns its config dataclass beside its code; this module composes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agent.config.loader import from_mapping, load_toml, to_mapping

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """Which robot backend to open: `sim` (the pybullet harness) or `hardware` (the real drivers)."""

    backend: str = "sim"
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class LoggingConfig:
    level: LogLevel = "INFO"


@dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """The root of the config file; every table in the file maps to one field here."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)


def load_config(path: Path | None) -> AgentConfig:
    """Read and validate `path`; `None` gives the defaults (the simulated robot)."""
    if path is None:
        return AgentConfig()
    return from_mapping(AgentConfig, load_toml(path))


__all__ = ["AgentConfig", "LoggingConfig", "RobotConfig", "from_mapping", "load_config", "to_mapping"]
