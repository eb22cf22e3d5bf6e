"""The simulated odometry: wheel error model, T265 error model and the kinematic base."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.types import BodyTwist
from harness.odometry_sim import (
    KinematicBase,
    SimulatedVisualOdometry,
    SteppedClock,
    VisualOdometryErrorParams,
    WheelErrorModel,
    WheelErrorParams,
)

pytestmark = pytest.mark.unit


def test_wheel_model_reads_zero_at_rest() -> None:
    model = WheelErrorModel(WheelErrorParams(), np.random.default_rng(1))
    assert model.measure(BodyTwist(), 0.02) == BodyTwist()


def test_wheel_model_scale_error_biases_the_mean() -> None:
    params = WheelErrorParams(slip_rate_per_s=0.0)
    model = WheelErrorModel(params, np.random.default_rng(3))
    readings = [model.measure(BodyTwist(0.2, 0.0, 0.0), 0.02).vx for _ in range(2000)]
    assert np.mean(readings) == pytest.approx(0.2 * model.linear_scale, rel=2e-3)
    assert model.linear_scale != 1.0


def test_wheel_model_is_deterministic_per_seed() -> None:
    a = WheelErrorModel(WheelErrorParams(), np.random.default_rng(5))
    b = WheelErrorModel(WheelErrorParams(), np.random.default_rng(5))
    twist = BodyTwist(0.1, 0.05, 0.2)
    assert [a.measure(twist, 0.02) for _ in range(50)] == [b.measure(twist, 0.02) for _ in range(50)]


def test_kinematic_base_stops_when_commands_stop() -> None:
    clock = SteppedClock(0.01)
    with KinematicBase(clock, watchdog_s=0.3) as base:
        for _ in range(25):
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            clock.sleep(0.02)
        assert base.true_twist().vx == pytest.approx(0.2)
        clock.sleep(0.6)  # no refresh: the watchdog brakes it
        assert base.true_twist() == BodyTwist()


def test_kinematic_base_honours_acceleration_limits() -> None:
    clock = SteppedClock(0.01)
    with KinematicBase(clock) as base:
        base.set_twist(BodyTwist(0.5, 0.0, 0.0))
        clock.sleep(0.1)
        assert base.true_twist().vx == pytest.approx(base.limits.max_linear_accel * 0.1)


def test_kinematic_base_wheel_odometry_follows_the_error_model() -> None:
    clock = SteppedClock(0.01)
    wheel = WheelErrorModel(
        WheelErrorParams(
            noise_relative_std=0.0,
            noise_linear_std=0.0,
            noise_angular_std=0.0,
            yaw_creep_per_m_std=0.0,
            slip_rate_per_s=0.0,
        ),
        np.random.default_rng(2),
    )
    with KinematicBase(clock, wheel_error=wheel) as base:
        for _ in range(100):
            base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            clock.sleep(0.02)
        odom = base.wheel_odometry()
        assert odom.pose.x == pytest.approx(base.true_pose().x * wheel.linear_scale, abs=0.002)


def _vo(
    params: VisualOdometryErrorParams, seed: int = 0
) -> tuple[SteppedClock, KinematicBase, SimulatedVisualOdometry]:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    return clock, base, SimulatedVisualOdometry(base.truth, params, np.random.default_rng(seed)).open()


def _quiet(**overrides: float) -> VisualOdometryErrorParams:
    """No random errors except those named."""
    zero = {
        "scale_std": 0.0,
        "drift_xy_per_sqrt_m": 0.0,
        "drift_yaw_per_sqrt_rad": 0.0,
        "yaw_bias_std": 0.0,
        "slow_scale_loss": 0.0,
        "noise_xy_std": 0.0,
        "noise_yaw_std": 0.0,
        "jump_probability": 0.0,
        "dropout_rate_per_s": 0.0,
    }
    zero.update(overrides)
    return VisualOdometryErrorParams(**zero)


def test_vo_under_reads_slow_translation() -> None:
    clock, base, vo = _vo(_quiet(slow_scale_loss=0.15, slow_speed=0.08))
    for _ in range(250):  # 5 s at 4 cm/s: half the slow threshold, so 7.5 % short
        base.set_twist(BodyTwist(0.04, 0.0, 0.0))
        clock.sleep(0.02)
        vo.latest()
    assert vo.latest().pose.x == pytest.approx(base.true_pose().x * (1 - 0.075), rel=0.02)
    vo.close()
    base.close()


def test_vo_jumps_after_an_in_place_rotation() -> None:
    clock, base, vo = _vo(_quiet(jump_probability=1.0, jump_xy_std=0.05))
    for _ in range(150):  # 3 s at 0.6 rad/s in place
        base.set_twist(BodyTwist(0.0, 0.0, 0.6))
        clock.sleep(0.02)
        vo.latest()
    for _ in range(100):
        base.set_twist(BodyTwist())
        clock.sleep(0.02)
        vo.latest()
    assert vo.jumps == 1
    assert math.hypot(vo.latest().pose.x, vo.latest().pose.y) > 1e-3  # the base never left the origin
    vo.close()
    base.close()


def test_vo_dropout_silences_the_stream_then_restarts_its_frame() -> None:
    params = _quiet(
        dropout_rate_per_s=1e-9,
        dropout_min_s=1.0,
        dropout_max_s=1.0,
        dropout_silent_probability=1.0,
        restart_probability=1.0,
    )
    clock, base, vo = _vo(params)
    stamps = []
    for k in range(200):  # 4 s at 0.2 m/s; a dropout is forced at 1 s
        if k == 50:
            vo._rng = _AlwaysDrop()
        elif k == 51:
            vo._rng = np.random.default_rng(0)
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        clock.sleep(0.02)
        stamps.append(vo.latest().stamp_ns)
    gaps = np.diff(stamps) * 1e-9
    assert gaps.max() == pytest.approx(1.0, abs=0.05)  # silent for the dropout
    assert vo.dropouts == 1
    assert vo.restarts == 1
    # the frame restarted where the base was when the stream came back, 2 s before the end
    assert vo.latest().pose.x == pytest.approx(
        base.true_pose().x - 2.0 * 0.2 - 0.2 * 1.0 + 0.2 * 1.0, abs=0.25
    )
    vo.close()
    base.close()


class _AlwaysDrop:
    """A stand-in random generator that starts a dropout on the next draw."""

    def random(self) -> float:
        return 0.0

    def uniform(self, low: float, high: float) -> float:
        return low

    def normal(self, mean: float, std: float) -> float:
        return mean
