"""A recorded T265 stream replayed through the filter: the jump after a spin is caught.

The fixture was made by `fixtures/make_t265_spin_jump.py` from the simulated T265: 3 s forward at
0.2 m/s, 3 s spinning at 0.6 rad/s, 3 s still, with a relocalisation jump when the spin ended.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent.clock import ManualClock
from agent.odometry.ekf import FusionConfig, OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.replay import ReplayPoseSource

pytestmark = pytest.mark.unit

FIXTURE = Path(__file__).parent / "fixtures" / "t265_spin_jump.jsonl"


def test_replayed_jump_is_rejected_then_reanchored_and_the_estimate_stays_put() -> None:
    clock = ManualClock()
    with ReplayPoseSource(FIXTURE, clock) as source:
        odometry_filter = OdometryFilter(FusionConfig())
        odometry = FusedOdometry(odometry_filter, clock, base=None, vo=source)
        for _ in range(180):
            estimate = odometry.poll()
            clock.advance(0.05)
    assert odometry_filter.stats.vo_pose_rejected >= 1
    assert odometry_filter.stats.vo_jump_reanchors == 1
    # the base really stopped at (0.6, 0.0): the recording's last pose is ~6 cm off, the estimate is not
    assert math.hypot(estimate.pose.x - 0.6, estimate.pose.y) < 0.02
