"""Gating, T265 confidence, stream loss and recovery, and mode-aware wheel updates of the fusion filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.config import from_mapping
from agent.errors import ConfigError
from agent.odometry.ekf import FusionConfig, OdometryFilter, Outcome
from agent.odometry.interface import VisualOdometrySample
from agent.odometry.modes import MotionMode
from agent.types import BodyTwist, Pose2D

pytestmark = pytest.mark.unit

DT_NS = 20_000_000
FORWARD = BodyTwist(0.2, 0.0, 0.0)
IDENTITY = Pose2D(0.0, 0.0, 0.0)


def drive(
    ekf: OdometryFilter,
    steps: int,
    *,
    vo_offset: Pose2D | None = IDENTITY,
    confidence: int = 3,
    start_step: int = 0,
    vo_frame: Pose2D = IDENTITY,
    rng: np.random.Generator | None = None,
):
    """Drive straight at 0.2 m/s: wheel at 50 Hz, and VO (true pose ⊕ offset, seen from `vo_frame`)."""
    rng = rng or np.random.default_rng(0)
    outcomes = []
    for k in range(start_step, start_step + steps):
        stamp = (k + 1) * DT_NS
        ekf.update_wheel(
            stamp, BodyTwist(0.2 + rng.normal(0, 0.005), rng.normal(0, 0.005), 0.0), MotionMode.PARALLEL
        )
        if vo_offset is not None:
            true = Pose2D(0.2 * stamp * 1e-9, 0.0, 0.0)
            seen = true.compose(vo_offset).relative_to(vo_frame)
            outcomes.append(ekf.update_vo(VisualOdometrySample(stamp + 1, seen, FORWARD, confidence)))
    return outcomes


def test_vo_jump_is_rejected_and_does_not_move_the_estimate() -> None:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 50)
    before = ekf.estimate().pose
    outcomes = drive(ekf, 10, vo_offset=Pose2D(0.15, -0.10, 0.05), start_step=50)
    assert outcomes == [Outcome.REJECTED] * 10
    assert ekf.stats.vo_pose_rejected == 10
    assert abs(ekf.estimate().pose.y - before.y) < 0.005


def test_persistent_vo_jump_is_reanchored_after_the_configured_time() -> None:
    ekf = OdometryFilter(FusionConfig(vo_reanchor_after_s=0.5))
    drive(ekf, 50)
    outcomes = drive(ekf, 60, vo_offset=Pose2D(0.15, -0.10, 0.05), start_step=50)
    assert ekf.stats.vo_jump_reanchors == 1
    assert outcomes[-1] is Outcome.FUSED  # fused again in the re-anchored frame
    assert abs(ekf.estimate().pose.y) < 0.01  # and the estimate never followed the jump


def test_low_confidence_samples_are_not_fused() -> None:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 20)
    outcomes = drive(ekf, 20, confidence=1, start_step=20)
    assert outcomes == [Outcome.LOW_CONFIDENCE] * 20
    assert ekf.stats.vo_low_confidence == 20


def test_stream_loss_is_detected_and_covariance_grows_on_wheels_alone() -> None:
    ekf = OdometryFilter(FusionConfig(vo_timeout_s=0.5))
    drive(ekf, 50)
    std_before = ekf.estimate().xy_std
    drive(ekf, 100, vo_offset=None, start_step=50)  # two seconds without VO
    assert ekf.check_vo_timeout(ekf.stamp_ns)
    assert ekf.stats.vo_losses == 1
    assert not ekf.estimate().vo_tracking
    assert ekf.estimate().xy_std > 2 * std_before
    assert abs(ekf.estimate().pose.x - 0.2 * 150 * 0.02) < 0.03  # still tracking on wheels


def test_recovery_reanchors_a_restarted_vo_frame_without_moving_the_estimate() -> None:
    ekf = OdometryFilter(FusionConfig(vo_timeout_s=0.5))
    drive(ekf, 50)
    drive(ekf, 50, vo_offset=None, start_step=50)
    ekf.check_vo_timeout(ekf.stamp_ns)
    before = ekf.estimate().pose
    restarted = Pose2D(2.0, 0.0, 0.0)  # the T265 came back with its origin where the base is now
    outcomes = drive(ekf, 30, vo_frame=restarted, start_step=100)
    assert outcomes[0] is Outcome.ANCHORED
    assert set(outcomes[1:]) == {Outcome.FUSED}
    assert ekf.stats.vo_recoveries == 1
    assert ekf.estimate().vo_tracking
    assert abs(ekf.estimate().pose.x - (before.x + 30 * 0.2 * 0.02)) < 0.02


def test_spin_mode_treats_linear_wheel_velocity_as_known_zero() -> None:
    ekf = OdometryFilter(FusionConfig())
    for k in range(50):  # the driver reports a spurious 5 cm/s while spinning in place
        ekf.update_wheel((k + 1) * DT_NS, BodyTwist(0.05, 0.0, 0.5), MotionMode.SPIN)
    est = ekf.estimate()
    assert abs(est.twist.vx) < 0.005
    assert math.hypot(est.pose.x, est.pose.y) < 0.005
    assert est.twist.wz == pytest.approx(0.5, abs=0.02)


def test_unknown_mode_fuses_all_three_wheel_components() -> None:
    ekf = OdometryFilter(FusionConfig())
    for k in range(50):
        ekf.update_wheel((k + 1) * DT_NS, BodyTwist(0.05, 0.0, 0.5), MotionMode.UNKNOWN)
    assert ekf.estimate().twist.vx == pytest.approx(0.05, abs=0.005)


def test_wheel_outlier_is_gated() -> None:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 50)
    assert ekf.update_wheel(51 * DT_NS, BodyTwist(3.0, 0.0, 0.0), MotionMode.PARALLEL) is Outcome.REJECTED
    assert ekf.stats.wheel_rejected == 1


def test_duplicate_vo_sample_is_ignored() -> None:
    ekf = OdometryFilter(FusionConfig())
    sample = VisualOdometrySample(DT_NS, Pose2D(0.0, 0.0, 0.0), None, 3)
    assert ekf.update_vo(sample) is Outcome.ANCHORED
    assert ekf.update_vo(sample) is Outcome.DUPLICATE


def test_fusion_config_rejects_a_zero_timeout_through_the_loader() -> None:
    with pytest.raises(ConfigError, match="vo_timeout_s"):
        from_mapping(FusionConfig, {"vo_timeout_s": 0.0})


def test_recovery_keeps_the_old_frame_when_the_t265_did_not_restart() -> None:
    ekf = OdometryFilter(FusionConfig(vo_timeout_s=0.5))
    drive(ekf, 50)
    drive(ekf, 50, vo_offset=None, start_step=50)
    ekf.check_vo_timeout(ekf.stamp_ns)
    outcomes = drive(ekf, 5, start_step=100)  # same frame as before the loss
    assert outcomes == [Outcome.FUSED] * 5
    assert ekf.stats.vo_frames_kept == 1
    assert ekf.stats.vo_anchors == 1  # only the first one


def test_tracking_failure_marks_the_frame_for_a_check() -> None:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 20)
    drive(ekf, 5, confidence=0, start_step=20)
    assert not ekf.estimate().vo_tracking
    outcomes = drive(ekf, 5, vo_frame=Pose2D(0.5, 0.5, 1.0), start_step=25)
    assert outcomes[0] is Outcome.ANCHORED
    assert ekf.estimate().vo_tracking


def test_fusion_config_rejects_a_negative_std_given_as_an_int() -> None:
    with pytest.raises(ValueError, match="accel_std_linear"):
        FusionConfig(accel_std_linear=-1)


def test_non_finite_vo_and_wheel_samples_are_rejected_and_leave_the_state_finite() -> None:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 20)
    nan = math.nan
    stamp = 21 * DT_NS
    outcome = ekf.update_vo(VisualOdometrySample(stamp, Pose2D(nan, 0.0, 0.0), BodyTwist(nan, 0, 0), 3))
    assert outcome is Outcome.REJECTED
    assert ekf.update_wheel(stamp + 1, BodyTwist(nan, 0.0, 0.0), MotionMode.UNKNOWN) is Outcome.REJECTED
    assert np.isfinite(ekf.x).all()
    assert np.isfinite(ekf.P).all()


def test_non_finite_vo_samples_are_dropped_even_when_they_would_anchor_the_frame() -> None:
    ekf = OdometryFilter(FusionConfig(vo_reanchor_after_s=0.1))
    nan_pose = Pose2D(math.nan, 0.0, 0.0)
    assert ekf.update_vo(VisualOdometrySample(DT_NS, nan_pose, None, 3)) is Outcome.REJECTED  # first
    for k in range(2, 30):  # long enough for a re-anchor, had they counted as jumps
        ekf.update_vo(VisualOdometrySample(k * DT_NS, nan_pose, None, 3))
    assert ekf.stats.vo_non_finite == 29
    assert ekf.stats.vo_anchors == 0
    drive(ekf, 20, start_step=30)
    assert np.isfinite(ekf.P).all()
    assert ekf.estimate().vo_tracking


def _correction_by_one_offset_sample(confidence: int) -> float:
    ekf = OdometryFilter(FusionConfig())
    drive(ekf, 50)
    before = ekf.estimate().pose.y
    stamp = 51 * DT_NS
    seen = Pose2D(0.2 * stamp * 1e-9, 0.01, 0.0)  # 1 cm to the left: inside the gate at either confidence
    assert ekf.update_vo(VisualOdometrySample(stamp, seen, None, confidence)) is Outcome.FUSED
    return ekf.estimate().pose.y - before


def test_medium_confidence_samples_are_fused_with_inflated_noise() -> None:
    medium, high = _correction_by_one_offset_sample(2), _correction_by_one_offset_sample(3)
    assert 0.0 < medium < high
