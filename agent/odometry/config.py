"""The `[odometry]` config table: fusion noise model, reset controller, trial gate and T265 mount."""

from __future__ import annotations

from dataclasses import dataclass, field

from agent.odometry.fusion import FusionConfig
from agent.odometry.reset import ResetConfig, TrialStartBounds
from agent.odometry.t265 import T265Config


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Everything the odometry subsystem reads from the config file, one sub-table per part."""

    fusion: FusionConfig = field(default_factory=FusionConfig)
    reset: ResetConfig = field(default_factory=ResetConfig)
    trial_gate: TrialStartBounds = field(default_factory=TrialStartBounds)
    t265: T265Config = field(default_factory=T265Config)
