"""Return to start in closed loop on the kinematic base with the odometry error models, and the trial gate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.base.interface import WheelOdometry
from agent.config import from_mapping
from agent.errors import ConfigError
from agent.odometry.config import OdometryConfig
from agent.odometry.ekf import FusionConfig, OdometryFilter, PoseEstimate
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.modes import MotionMode
from agent.odometry.resetter import OdometryResetter
from agent.odometry.return_to_start import (
    ResetConfig,
    ResetNotConvergedError,
    ResetResult,
    ResetTimeoutError,
    ReturnToStart,
    TrialStartBounds,
    TrialStartRefusedError,
    require_trial_may_start,
    trial_may_start,
)
from agent.types import BodyTwist, Pose2D
from harness.odometry_sim import KinematicBase, SteppedClock, run_reset_trial

pytestmark = pytest.mark.unit


def _perfect_rig() -> tuple[SteppedClock, KinematicBase, ReturnToStart]:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()  # no wheel error
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    return clock, base, ReturnToStart(base, odometry, clock, ResetConfig())


def test_reset_reaches_the_goal_within_tolerance_with_perfect_odometry() -> None:
    _, base, controller = _perfect_rig()
    goal = Pose2D(0.8, -0.4, 1.2)
    result = controller.drive_to(goal)
    true_error = base.true_pose().relative_to(goal)
    cfg = controller.config
    assert math.hypot(true_error.x, true_error.y) <= cfg.position_tolerance
    assert abs(true_error.yaw) <= cfg.yaw_tolerance
    assert result.position_error <= cfg.position_tolerance
    assert base.true_twist() == BodyTwist()
    base.close()


def test_reset_respects_the_speed_limits() -> None:
    clock, base, controller = _perfect_rig()
    speeds: list[float] = []
    clock.add_stepper(lambda _dt: speeds.append(math.hypot(base.true_twist().vx, base.true_twist().vy)))
    controller.drive_to(Pose2D(2.0, 0.0, 0.0))
    assert max(speeds) <= controller.config.max_linear_speed + 1e-9
    base.close()


def test_reset_past_its_time_limit_raises_with_the_result_and_stops_the_base() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    controller = ReturnToStart(base, odometry, clock, ResetConfig(time_limit_s=2.0))
    with pytest.raises(ResetTimeoutError) as caught:
        controller.drive_to(Pose2D(3.0, 0.0, 0.0))
    assert caught.value.result.position_error > 1.0
    clock.sleep(1.0)
    assert base.true_twist() == BodyTwist()
    base.close()


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_fused_reset_with_the_error_models_ends_near_the_perturbed_start(seed: int) -> None:
    outcome = run_reset_trial(seed, "fused")
    assert outcome.failure is None
    assert outcome.position_error < 0.05
    assert outcome.yaw_error < math.radians(3.0)


def test_reset_waits_for_the_t265_after_a_dropout_and_drives_again(monkeypatch: pytest.MonkeyPatch) -> None:
    drives: list[Pose2D] = []
    drive_to = ReturnToStart.drive_to

    def counting_drive_to(self: ReturnToStart, goal: Pose2D) -> ResetResult:
        drives.append(goal)
        return drive_to(self, goal)

    monkeypatch.setattr(ReturnToStart, "drive_to", counting_drive_to)
    outcome = run_reset_trial(76, "fused")  # seed 76: T265 tracking fails during the final spin
    assert len(drives) == 3  # the episode's approach, the reset, and the reset again after the wait
    assert drives[1] == drives[2]
    assert outcome.fusion_stats.vo_frames_kept >= 1  # it came back in its old frame
    assert outcome.failure is None
    assert outcome.yaw_error < math.radians(1.0)


def test_gate_refuses_the_trial_after_the_t265_restarted_its_frame() -> None:
    outcome = run_reset_trial(2, "fused")  # seed 2: the T265 restarts its frame mid-episode
    assert outcome.fusion_stats.vo_anchors == 2
    assert outcome.failure is not None
    assert outcome.failure.startswith("TrialStartRefusedError")
    assert "position std" in outcome.failure


def _result(error: Pose2D, covariance: np.ndarray) -> ResetResult:
    estimate = PoseEstimate(0, error, BodyTwist(), covariance, True)
    return ResetResult(Pose2D(0.0, 0.0, 0.0), estimate, error, 10.0, 1)


def test_trial_may_start_after_a_good_reset() -> None:
    decision = trial_may_start(
        _result(Pose2D(0.005, 0.0, 0.005), np.diag([1e-4, 1e-4, 1e-4])), TrialStartBounds()
    )
    assert decision.allowed
    assert decision.reasons == ()


def test_trial_refused_when_the_covariance_is_above_bound() -> None:
    decision = trial_may_start(
        _result(Pose2D(0.0, 0.0, 0.0), np.diag([0.01, 1e-4, 1e-4])), TrialStartBounds()
    )
    assert not decision.allowed
    assert "position std" in decision.reasons[0]


def test_trial_refused_when_the_reset_error_is_above_bound() -> None:
    with pytest.raises(TrialStartRefusedError, match="yaw error"):
        require_trial_may_start(_result(Pose2D(0.0, 0.0, 0.1), np.diag([1e-4] * 3)), TrialStartBounds())


def test_the_configured_gate_admits_the_std_of_a_25_trial_run() -> None:
    gate = OdometryConfig().trial_gate  # measured: 0.075 m after the 25th reset; yaw extrapolated
    covariance = np.diag([0.075**2, 0.075**2, 0.044**2])
    decision = trial_may_start(_result(Pose2D(0.005, 0.0, 0.005), covariance), gate)
    assert decision.allowed


def test_the_configured_gate_still_refuses_an_uncertain_or_missed_start() -> None:
    gate = OdometryConfig().trial_gate
    lost = trial_may_start(_result(Pose2D(0.0, 0.0, 0.0), np.diag([0.21**2, 1e-4, 1e-4])), gate)
    assert not lost.allowed
    assert "position std" in lost.reasons[0]
    turned = trial_may_start(_result(Pose2D(0.0, 0.0, 0.0), np.diag([1e-4, 1e-4, 0.11**2])), gate)
    assert not turned.allowed
    assert "yaw std" in turned.reasons[0]
    missed = trial_may_start(_result(Pose2D(0.04, 0.0, 0.0), np.diag([1e-4] * 3)), gate)
    assert not missed.allowed
    assert "position error" in missed.reasons[0]


def test_a_partial_trial_gate_table_keeps_the_run_length_default() -> None:
    config = from_mapping(OdometryConfig, {"trial_gate": {"max_position_error": 0.02}})
    assert config.trial_gate.max_position_std == OdometryConfig().trial_gate.max_position_std
    assert config.trial_gate.max_yaw_std == OdometryConfig().trial_gate.max_yaw_std


def test_reset_config_rejects_an_approach_faster_than_the_maximum() -> None:
    with pytest.raises(ConfigError, match="approach_linear_speed"):
        from_mapping(ResetConfig, {"approach_linear_speed": 0.5, "max_linear_speed": 0.3})


def test_gate_refuses_a_wheel_only_reset_as_too_uncertain() -> None:
    outcome = run_reset_trial(0, "wheel")
    assert outcome.failure is not None
    assert "std" in outcome.failure


def test_a_gap_without_polls_is_bridged_with_the_base_odometry_pose() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    clock.sleep(0.02)
    odometry.poll()  # the first wheel sample: the baseline
    for _ in range(100):  # a primitive drives for 2 s and nobody polls the odometry
        base.set_twist(BodyTwist(0.2, 0.0, 0.3))
        clock.sleep(0.02)
    base.stop()
    clock.sleep(0.5)
    estimate = odometry.poll()
    truth = base.true_pose()
    assert math.hypot(estimate.pose.x - truth.x, estimate.pose.y - truth.y) < 0.01
    assert odometry.filter.stats.odometry_increments == 1
    base.close()


def test_resetter_reports_a_reached_goal_for_the_loop() -> None:
    _, base, controller = _perfect_rig()
    # The loosest std gate the ranges allow: this test is about the report, not the gate.
    resetter = OdometryResetter(controller, TrialStartBounds(max_position_std=0.3, max_yaw_std=0.5))
    report = resetter.return_to_start(Pose2D(0.3, 0.1, 0.2))
    assert report.ok
    assert len(report.covariance) == 9
    assert math.hypot(report.error.x, report.error.y) <= controller.config.position_tolerance
    assert resetter.trial_may_start()
    base.close()


def test_resetter_turns_a_timeout_into_a_failed_report() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    controller = ReturnToStart(base, odometry, clock, ResetConfig(time_limit_s=1.0))
    report = OdometryResetter(controller, TrialStartBounds()).return_to_start(Pose2D(3.0, 0.0, 0.0))
    assert not report.ok
    assert "ran past" in report.detail
    base.close()


def test_reset_config_rejects_a_negative_time_limit_given_as_an_int() -> None:
    with pytest.raises(ValueError, match="time_limit_s"):
        ResetConfig(time_limit_s=-1)


def test_a_gap_after_polled_motion_is_bridged_once_and_the_stopped_twist_is_accepted() -> None:
    clock = SteppedClock(0.005)
    base = KinematicBase(clock).open()  # no wheel error: its odometry is the truth
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    clock.sleep(0.015)  # each poll comes 15 ms after a wheel sample, as on the robot
    for _ in range(100):  # polled driving: the filter predicts those 15 ms past each sample
        base.set_twist(BodyTwist(0.3, 0.0, 0.0))
        clock.sleep(0.02)
        odometry.poll()
    error_before = odometry.poll().pose.x - base.true_pose().x
    for _ in range(100):  # a primitive drives on for 2 s and stops; nobody polls
        base.set_twist(BodyTwist(0.3, 0.0, 0.0))
        clock.sleep(0.02)
    base.stop()
    clock.sleep(0.5)
    after_gap = odometry.poll()
    assert odometry.filter.stats.odometry_increments == 1
    assert odometry.filter.stats.wheel_rejected == 0  # the stopped base's zero twist was not gated out
    assert after_gap.pose.x - base.true_pose().x == pytest.approx(error_before, abs=5e-4)
    for _ in range(50):
        clock.sleep(0.02)
        odometry.poll()
    assert odometry.poll().pose.x - base.true_pose().x == pytest.approx(error_before, abs=5e-4)
    base.close()


def test_a_first_poll_long_after_construction_keeps_the_start_covariance() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    clock.sleep(0.05)  # the base reports odometry before the odometry is made, as on the robot
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    start_std = odometry.filter.estimate().yaw_std
    clock.sleep(3.0)  # nobody polls (robot opened, loop not started): the base stands still
    estimate = odometry.poll()
    # bridged with the base's own (zero) increment, not 3 s of blind prediction (yaw std ~0.7 rad)
    assert estimate.yaw_std == pytest.approx(start_std, abs=1e-3)
    assert estimate.xy_std < 0.005
    base.close()


def test_late_wheel_frames_and_stalls_leave_a_standing_base_localised() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock, feedback_lag_s=0.25).open()  # a driver reading a receive backlog
    clock.sleep(0.5)
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    start_std = odometry.poll().yaw_std
    for _ in range(5):
        for _ in range(50):  # 1 s of polls, each a quarter second ahead of the newest frame
            clock.sleep(0.02)
            odometry.poll(MotionMode.STOPPED)
        clock.sleep(1.0)  # the process stalls; the kernel keeps receiving frames
    forecast = odometry.poll(MotionMode.STOPPED)
    assert forecast.stamp_ns == clock.now_ns()
    # The forecasts past the newest frame were not kept: the filter stays where its frames left it,
    # and 5 s of stalls added nothing to what it knows (kept, they took the yaw std to 0.047 rad).
    newest = base.wheel_odometry()
    assert odometry.filter.stamp_ns == newest.stamp_ns
    measured = odometry.filter.estimate()
    assert measured.yaw_std < start_std + 0.005, measured
    assert measured.xy_std < 0.005, measured
    base.close()


@pytest.mark.parametrize("lag_s", [0.5, 2.0])
def test_a_reset_reaches_its_goal_when_every_wheel_frame_is_read_seconds_late(lag_s: float) -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock, feedback_lag_s=lag_s).open()  # no wheel error: what is left is the lag
    clock.sleep(lag_s + 0.1)
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    controller = ReturnToStart(base, odometry, clock, ResetConfig())
    goal = Pose2D(0.15, 0.0, 0.1)
    # Driving on the late pose itself overshot and never converged from a lag of 1 s.
    result = controller.reset(goal, TrialStartBounds(max_position_std=0.1, max_yaw_std=0.06))
    truth = base.true_pose().relative_to(goal)
    assert math.hypot(truth.x, truth.y) <= ResetConfig().position_tolerance, (truth, result)
    assert abs(truth.yaw) <= ResetConfig().yaw_tolerance, (truth, result)
    base.close()


class _StillMovingOdometry:
    """An estimate inside the goal's tolerance whose twist never comes to rest: wheel frames still
    arriving late, as a driver draining a receive backlog reads them (seen in User-Mode Linux)."""

    vo = None

    def __init__(self, clock: SteppedClock) -> None:
        self.clock = clock

    def poll(self, mode: object = None) -> PoseEstimate:
        return PoseEstimate(
            self.clock.now_ns(), Pose2D(0.0, 0.0, 0.0), BodyTwist(0.03, 0.0, 0.0), np.eye(3) * 1e-6, False
        )

    def measured(self) -> PoseEstimate:
        return self.poll()


def test_a_reset_is_not_reported_reached_while_the_estimate_still_moves() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    controller = ReturnToStart(base, _StillMovingOdometry(clock), clock, ResetConfig())  # type: ignore[arg-type]
    with pytest.raises(ResetNotConvergedError) as caught:
        controller.drive_to(Pose2D(0.0, 0.0, 0.0))
    assert caught.value.result.position_error == 0.0  # in tolerance, but never at rest
    assert base.true_twist() == BodyTwist()
    base.close()


class _StallingBase:
    """A base whose wheel frames stop arriving while `stalled` (the driver's newest 0x221 stays put)."""

    def __init__(self, base: KinematicBase) -> None:
        self.base = base
        self.stalled = False
        self._held = base.wheel_odometry()

    def wheel_odometry(self) -> object:
        if not self.stalled:
            self._held = self.base.wheel_odometry()
        return self._held


def test_polls_through_a_stall_of_wheel_frames_do_not_inflate_the_yaw_std() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock).open()
    clock.sleep(0.05)
    stalling = _StallingBase(base)
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=stalling, vo=None)  # type: ignore[arg-type]
    for _ in range(10):
        clock.sleep(0.02)
        odometry.poll()
    yaw_std_before = odometry.poll().yaw_std
    stalling.stalled = True  # the control loop goes on polling for 0.6 s with no new wheel frame
    for _ in range(30):
        clock.sleep(0.02)
        odometry.poll()
    stalling.stalled = False
    clock.sleep(0.02)
    estimate = odometry.poll()
    # bridged with the base's own (zero) increment; 0.6 s of blind prediction gave 0.039 rad
    assert estimate.yaw_std == pytest.approx(yaw_std_before, abs=2e-3)
    assert odometry.filter.stats.odometry_increments == 1
    base.close()


class _LateCorrectedBase(KinematicBase):
    """Wheel odometry (pose and twist) that misses `lost_share` of the motion since its last check,
    until the base has stood still for `check_after_s`: then the base's own odometers correct the pose,
    as the Ranger driver's 0x311 window does (0x221 frames lost in a stall; the window closes at the
    first 0x311 at standstill)."""

    def __init__(self, clock: SteppedClock, *, lost_share: float, check_after_s: float = 0.2) -> None:
        super().__init__(clock)
        self.lost_share = lost_share
        self.check_after_s = check_after_s
        self._anchor = Pose2D(0.0, 0.0, 0.0)  # the true odom pose at the last check
        self._still_s = 0.0
        self.corrections = 0
        clock.add_stepper(self._check)

    def _check(self, dt_s: float) -> None:
        self._still_s = self._still_s + dt_s if self.true_twist() == BodyTwist() else 0.0
        if self._still_s >= self.check_after_s and self._odom is not None:
            if math.dist(self._odom.pose[:2], self._anchor[:2]) >= 1e-3:
                self.corrections += 1
            self._anchor = self._odom.pose

    def odometry_settled(self, since_ns: int | None = None) -> bool:
        odom = self._odom
        return odom is None or math.dist(odom.pose[:2], self._anchor[:2]) < 1e-3

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        odom = super()._wheel_odometry(max_age_s)
        moved = self._anchor.inverse().compose(odom.pose)
        k = 1.0 - self.lost_share
        pose = self._anchor.compose(Pose2D(k * moved.x, k * moved.y, k * moved.yaw))
        twist = BodyTwist(k * odom.twist.vx, k * odom.twist.vy, k * odom.twist.wz)
        return odom._replace(pose=pose, twist=twist, corrections=self.corrections)


def test_a_reset_waits_for_the_base_odometers_to_correct_the_pose_before_it_calls_itself_done() -> None:
    clock = SteppedClock(0.01)
    base = _LateCorrectedBase(clock, lost_share=0.1, check_after_s=0.6).open()
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    controller = ReturnToStart(base, odometry, clock, ResetConfig())
    goal = Pose2D(0.3, 0.0, 0.0)
    result = controller.drive_to(goal)
    truth = base.true_pose().relative_to(goal)
    # Taken before the odometers' check, the first round's stop is 3.3 cm past the goal (0.3 / 0.9)
    assert math.hypot(truth.x, truth.y) <= ResetConfig().position_tolerance, (truth, result)
    base.close()
