"""The `[odometry]` config table: fusion noise model, reset controller, trial gate and T265 mount."""

from __future__ import annotations

from dataclasses import dataclass, field

from agent.odometry.ekf import FusionConfig
from agent.odometry.return_to_start import ResetConfig, TrialStartBounds
from agent.odometry.t265 import T265Config
from agent.ranges import positive

_GATE = "as far off as a start-pose jitter may be (within reach of the object)"


@dataclass(frozen=True, kw_only=True)
class RunTrialStartBounds(TrialStartBounds):
    """`TrialStartBounds` with std bounds that let a 25-trial run (5 x 5) finish.

    The fused estimate has no absolute fix: its std only grows, with every metre driven and radian
    turned, at the filter's modelled VO drift (`FusionConfig.vo_drift_xy_per_sqrt_m`, larger when slow,
    as a reset's approach is). `TrialStartBounds`' std bounds refuse starts well before a 25-trial run
    ends; these are what the pybullet robot's estimate reaches by its 25th trial, with some headroom
    (the figures are in docs/experiments.md). What stays as strict: the estimate's distance from the
    reset goal. What is weaker: a start is no longer refused for a slow, *modelled* accumulation of
    uncertainty over a run, which the simulated T265 drifts less than the filter assumes. A gate on the
    std growth since the run's anchor (the stricter design) needs the gate itself to change
    (`agent/odometry/return_to_start.py`). A config file's `[odometry.trial_gate]` table starts from these
    defaults.
    """

    # m, worst horizontal axis, over a 25-trial run (see above); the same ranges as TrialStartBounds'
    max_position_std: float = positive(0.2, 0.3, "m", _GATE)
    max_yaw_std: float = positive(0.1, 0.5, "rad", _GATE)  # over a 25-trial run (see above)


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Everything the odometry subsystem reads from the config file, one sub-table per part."""

    fusion: FusionConfig = field(default_factory=FusionConfig)
    reset: ResetConfig = field(default_factory=ResetConfig)
    trial_gate: RunTrialStartBounds = field(default_factory=RunTrialStartBounds)
    t265: T265Config = field(default_factory=T265Config)
