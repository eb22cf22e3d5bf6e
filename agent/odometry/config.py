"""The `[odometry]` config table: fusion noise model, reset controller, trial gate and T265 mount."""

from __future__ import annotations

from dataclasses import dataclass, field

from agent.odometry.fusion import FusionConfig
from agent.odometry.reset import ResetConfig, TrialStartBounds
from agent.odometry.t265 import T265Config
from agent.ranges import positive

_GATE = "as far off as a start-pose jitter may be (within reach of the object)"


@dataclass(frozen=True, kw_only=True)
class RunTrialStartBounds(TrialStartBounds):
    """`TrialStartBounds` with std bounds that let a 25-trial run (5 x 5) finish.

    The fused estimate has no absolute fix: its std only grows, with every metre driven and radian
    turned, at the filter's modelled VO drift (`FusionConfig.vo_drift_xy_per_sqrt_m` 0.01, 0.04 when
    slow, as a reset's approach is; yaw 0.005 rad/sqrt(rad)). Measured on the pybullet robot with its
    simulated T265 (catalogue v3-v4, 5 x 5 runs on A1, A2, B1): xy std 0.008-0.009 m after the first
    reset, growing about 2.3e-4 m² of variance per trial, 0.060-0.075 m after the 25th; yaw std
    0.036 rad by trial 17 on A2 (so about 0.044 rad by the 25th). `TrialStartBounds`' 0.03 m and
    0.035 rad refuse trials 6-8 and 17; 0.10 m and 0.06 rad are the 25-trial figures with about 30 %
    headroom. What stays as strict: the estimate's distance from the reset goal (3 cm, 2 deg). What is
    weaker: a start is no longer refused for a slow, *modelled* accumulation of up to 10 cm and 3.4 deg
    (1 sigma) over a run; the sim T265 actually drifts 0.005 m/sqrt(m), 2-8 times less than the filter
    assumes. A gate on the std growth since the run's anchor (the stricter design) needs the gate itself
    to change (`agent/odometry/reset.py`). A config file's `[odometry.trial_gate]` table starts from
    these defaults.
    """

    # m, worst horizontal axis, over a 25-trial run (see above); the same ranges as TrialStartBounds'
    max_position_std: float = positive(0.10, 0.3, "m", _GATE)
    max_yaw_std: float = positive(0.06, 0.5, "rad", _GATE)  # over a 25-trial run (see above)


@dataclass(frozen=True, kw_only=True)
class OdometryConfig:
    """Everything the odometry subsystem reads from the config file, one sub-table per part."""

    fusion: FusionConfig = field(default_factory=FusionConfig)
    reset: ResetConfig = field(default_factory=ResetConfig)
    trial_gate: RunTrialStartBounds = field(default_factory=RunTrialStartBounds)
    t265: T265Config = field(default_factory=T265Config)
