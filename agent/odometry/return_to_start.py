"""Return to start: drive the base from its fused estimate to a goal SE2 pose, and gate the next trial.

The Ranger drives one motion mode per command (ranger-mini-2-can.md §4), so the controller moves in
rounds: translate in parallel mode (no rotation), then spin in place, then check both tolerances.
Speeds follow a trapezoid under the speed and acceleration limits, slowing to an approach speed near
the goal so the odometry keeps up. Every wait goes through the `Clock`, so it runs in simulated time.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from agent.base.command_history import CommandHistory
from agent.base.interface import (
    RANGER_MAX_ANGULAR,
    RANGER_MAX_LINEAR,
    REST_ANGULAR_SPEED,
    REST_LINEAR_SPEED,
    MobileBase,
)
from agent.clock import Clock
from agent.errors import AgentError, DeviceTimeoutError, StaleDataError
from agent.odometry.ekf import PoseEstimate
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.modes import MotionMode, mode_for_twist
from agent.ranges import check_ranges, positive
from agent.types import ZERO_BODY_TWIST, BodyTwist, Pose2D, wrap_angle

log = logging.getLogger(__name__)


_BASE = "the Ranger Mini 2's ceiling (BaseLimits)"
_ACCEL = "BaseLimits' ceiling (no vendor figure: UNCONFIRMED)"
_NEAR = "the last few centimetres (or degrees) of the approach"
_CREEP = "a real base's dead band is a few cm/s"
_TOL = "a start pose this far off is a different start"
_REST = '"at rest": a creep, not a motion'
_GATE = "as far off as a start-pose jitter may be (within reach of the object)"


@dataclass(frozen=True, kw_only=True)
class ResetConfig:
    """Limits and tolerances of the return-to-start controller (m, rad, s)."""

    max_linear_speed: float = positive(0.3, RANGER_MAX_LINEAR, "m/s", _BASE)
    max_angular_speed: float = positive(0.6, RANGER_MAX_ANGULAR, "rad/s", _BASE)
    max_linear_accel: float = positive(0.5, 2.0, "m/s²", _ACCEL)
    max_angular_accel: float = positive(1.0, 5.0, "rad/s²", _ACCEL)
    # m: inside this, at most the approach speed
    approach_distance: float = positive(0.08, 0.5, "m", _NEAR)
    approach_linear_speed: float = positive(0.04, RANGER_MAX_LINEAR, "m/s", _BASE)
    approach_angle: float = positive(0.15, 0.5, "rad", _NEAR)
    approach_angular_speed: float = positive(0.12, RANGER_MAX_ANGULAR, "rad/s", _BASE)
    # m/s: slower commands do not move a real base
    min_linear_speed: float = positive(0.01, 0.1, "m/s", _CREEP)
    min_angular_speed: float = positive(0.03, 0.3, "rad/s", _CREEP)
    position_tolerance: float = positive(0.01, 0.1, "m", _TOL)
    yaw_tolerance: float = positive(0.008, 0.1, "rad", _TOL)  # 0.46 deg
    settle_linear_speed: float = positive(REST_LINEAR_SPEED, 0.1, "m/s", _REST)  # "at rest" for the estimate
    settle_angular_speed: float = positive(REST_ANGULAR_SPEED, 0.3, "rad/s", _REST)
    # on the wheel frames' own stamps: the base's time to come to rest
    settle_timeout_s: float = positive(1.5, 10.0, "s", "the base stops from 1.5 m/s in about a second")
    # ...and on the clock, this much longer for those frames to be read (a loaded machine reads late)
    max_feedback_lag_s: float = positive(5.0, 30.0, "s", "a receive backlog of a loaded machine")
    control_period_s: float = positive(0.02, 0.2, "s", "within the Ranger driver's hold_time")
    time_limit_s: float = positive(90.0, 600.0, "s", "a return to start takes a minute or two at most")
    max_rounds: int = 4
    # `reset()`: when the gate refuses, hold still up to `vo_wait_s` for the T265 to track again, then
    # drive again from the corrected estimate; at most `gate_retries` times.
    gate_retries: int = 2
    vo_wait_s: float = positive(5.0, 60.0, "s", "the T265 relocalises within seconds or not at all")

    def __post_init__(self) -> None:
        check_ranges(self)
        for f in fields(self):  # every float field (an int given for one is checked too)
            value = getattr(self, f.name)
            if f.type in ("float", float) and not (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value > 0.0
            ):
                raise ValueError(f"{f.name} = {value!r}: expected a positive number")
        if self.max_rounds < 1:
            raise ValueError(f"max_rounds = {self.max_rounds!r}: expected >= 1")
        if self.gate_retries < 0:
            raise ValueError(f"gate_retries = {self.gate_retries!r}: expected >= 0")
        if self.approach_linear_speed > self.max_linear_speed:
            raise ValueError("approach_linear_speed must not exceed max_linear_speed")
        if self.approach_angular_speed > self.max_angular_speed:
            raise ValueError("approach_angular_speed must not exceed max_angular_speed")


@dataclass(frozen=True, kw_only=True)
class TrialStartBounds:
    """When a trial may start after a reset: estimated error and its uncertainty under bound."""

    max_position_error: float = positive(0.03, 0.3, "m", _GATE)
    max_yaw_error: float = positive(0.035, 0.5, "rad", _GATE)  # 2 deg
    max_position_std: float = positive(0.03, 0.3, "m", _GATE)  # worst horizontal axis
    max_yaw_std: float = positive(0.035, 0.5, "rad", _GATE)

    def __post_init__(self) -> None:
        check_ranges(self)


class ResetResult(NamedTuple):
    """Where a reset ended, as far as the robot knows: the estimate and its error from the goal."""

    goal: Pose2D
    estimate: PoseEstimate
    error: Pose2D  # estimate in the goal's frame: goal⁻¹ ⊕ estimate
    duration_s: float
    rounds: int

    @property
    def position_error(self) -> float:
        return math.hypot(self.error.x, self.error.y)

    @property
    def yaw_error(self) -> float:
        return abs(self.error.yaw)

    @property
    def covariance(self) -> np.ndarray:
        """3x3 covariance of the final pose estimate (px, py, yaw)."""
        return self.estimate.covariance


class ResetError(AgentError):
    """A reset did not reach its goal; `result` says where it ended."""

    def __init__(self, message: str, result: ResetResult) -> None:
        super().__init__(message)
        self.result = result


class ResetTimeoutError(ResetError, TimeoutError):
    """The reset ran past its time limit."""


class ResetNotConvergedError(ResetError):
    """The reset used all its translate/rotate rounds without ending inside both tolerances."""


class TrialStartRefusedError(AgentError):
    """The gate refused the next trial: the reset's error or uncertainty is above bound."""

    def __init__(self, message: str, result: ResetResult, reasons: tuple[str, ...]) -> None:
        super().__init__(message)
        self.result = result
        self.reasons = reasons


class TrialStartDecision(NamedTuple):
    allowed: bool
    reasons: tuple[str, ...]  # empty when allowed


def trial_may_start(result: ResetResult, bounds: TrialStartBounds) -> TrialStartDecision:
    """Allow the next trial only if the estimated reset error and its standard deviations are in bound."""
    reasons = []
    if result.position_error > bounds.max_position_error:
        reasons.append(f"position error {result.position_error:.3f} m > {bounds.max_position_error} m")
    if result.yaw_error > bounds.max_yaw_error:
        reasons.append(f"yaw error {result.yaw_error:.4f} rad > {bounds.max_yaw_error} rad")
    if result.estimate.xy_std > bounds.max_position_std:
        reasons.append(f"position std {result.estimate.xy_std:.3f} m > {bounds.max_position_std} m")
    if result.estimate.yaw_std > bounds.max_yaw_std:
        reasons.append(f"yaw std {result.estimate.yaw_std:.4f} rad > {bounds.max_yaw_std} rad")
    return TrialStartDecision(not reasons, tuple(reasons))


def require_trial_may_start(result: ResetResult, bounds: TrialStartBounds) -> None:
    """`TrialStartRefusedError` naming every bound exceeded, else nothing."""
    decision = trial_may_start(result, bounds)
    if not decision.allowed:
        message = "trial may not start: " + "; ".join(decision.reasons)
        raise TrialStartRefusedError(message, result, decision.reasons)


def perturbed_goal(start: Pose2D, perturbation: Pose2D) -> Pose2D:
    """The reset goal: the trial's start pose moved by a perturbation expressed in the start frame."""
    return start.compose(perturbation)


def random_perturbation(rng: np.random.Generator, max_xy: float = 0.05, max_yaw: float = 0.087) -> Pose2D:
    """A uniform random SE2 perturbation within ±`max_xy` m and ±`max_yaw` rad (system.md, Reset)."""
    return Pose2D(
        float(rng.uniform(-max_xy, max_xy)),
        float(rng.uniform(-max_xy, max_xy)),
        float(rng.uniform(-max_yaw, max_yaw)),
    )


def _ramp(target: float, previous: float, accel: float, dt: float) -> float:
    """Limit the change of a speed magnitude to `accel·dt` per tick."""
    return min(target, previous + accel * dt)


class ReturnToStart:
    """Drives `base` to a goal from `odometry`'s estimate; see the module docstring."""

    def __init__(self, base: MobileBase, odometry: FusedOdometry, clock: Clock, config: ResetConfig) -> None:
        self.base = base
        self.odometry = odometry
        self.clock = clock
        self.config = config
        self._mode = MotionMode.STOPPED
        self._round = 0
        self._sent = CommandHistory()  # what the base was told, since when

    def reset(self, goal: Pose2D, bounds: TrialStartBounds) -> ResetResult:
        """Drive to `goal` until the trial gate allows the next trial; the loop's entry point.

        Raises a `ResetError` when the goal cannot be reached, `TrialStartRefusedError` when it was
        reached but the estimate is still not good enough after `gate_retries` VO waits and re-drives.
        """
        result = self.drive_to(goal)
        for _ in range(self.config.gate_retries):
            if trial_may_start(result, bounds).allowed:
                return result
            if not self._wait_for_vo():
                break
            log.info("reset: T265 tracking again; driving once more from the corrected estimate")
            result = self.drive_to(goal)
        require_trial_may_start(result, bounds)
        return result

    def _wait_for_vo(self) -> bool:
        """Hold still until the fused estimate tracks the T265 again; False if it does not in time."""
        if self.odometry.vo is None:
            return False
        until_ns = self.clock.now_ns() + round(self.config.vo_wait_s * 1e9)
        while self.clock.now_ns() < until_ns:
            self.base.set_twist(ZERO_BODY_TWIST)
            self.clock.sleep(self.config.control_period_s)
            if self.odometry.poll(self._mode).vo_tracking:
                return True
        return False

    def drive_to(self, goal: Pose2D) -> ResetResult:
        """Reach `goal` (odom frame) within both tolerances; raises a `ResetError` with the result if not.

        The base is commanded to zero on every exit, including errors.
        """
        cfg = self.config
        start_ns = self.clock.now_ns()
        deadline_ns = start_ns + round(cfg.time_limit_s * 1e9)
        log.info("reset: driving to %s", goal)
        try:
            for rounds in range(1, cfg.max_rounds + 1):
                self._round = rounds
                self._translate(goal, deadline_ns)
                self._rotate(goal, deadline_ns)
                estimate, at_rest = self._settle(deadline_ns)
                result = self._result(goal, estimate, start_ns, rounds)
                within = (
                    result.position_error <= cfg.position_tolerance and result.yaw_error <= cfg.yaw_tolerance
                )
                # Only an estimate at rest says where the base stopped: one that still moves after the
                # settle time (late wheel frames still arriving) says where it was, so drive another round.
                if within and at_rest:
                    log.info(
                        "reset reached goal in %.1f s, %d round(s): error %.4f m, %.4f rad",
                        result.duration_s,
                        rounds,
                        result.position_error,
                        result.yaw_error,
                    )
                    return result
                if within:
                    log.info("reset: within tolerance but the estimate still moves; another round")
            raise ResetNotConvergedError(
                f"reset not within tolerance at rest after {cfg.max_rounds} rounds: "
                f"{result.position_error:.3f} m, {result.yaw_error:.4f} rad",
                result,
            )
        except _DeadlineReachedError as err:
            result = self._result(goal, err.estimate, start_ns, err.rounds)
            message = (
                f"reset ran past {cfg.time_limit_s} s: "
                f"{result.position_error:.3f} m, {result.yaw_error:.4f} rad off"
            )
            raise ResetTimeoutError(message, result) from None
        finally:
            self.base.stop()

    def _result(self, goal: Pose2D, estimate: PoseEstimate, start_ns: int, rounds: int) -> ResetResult:
        error = estimate.pose.relative_to(goal)
        return ResetResult(goal, estimate, error, (self.clock.now_ns() - start_ns) * 1e-9, rounds)

    def _tick(self, command: BodyTwist, deadline_ns: int) -> PoseEstimate:
        """Send `command`, wait one control period, fuse what arrived; raise at the deadline."""
        if not command.is_zero():
            self._mode = mode_for_twist(command)  # while braking the wheels stay in the last mode
        sent = self.base.set_twist(command)
        self._sent.record(self.clock.now_ns(), sent)
        self.clock.sleep(self.config.control_period_s)
        self.odometry.poll(self._mode)
        estimate = self._predicted()
        if self.clock.now_ns() > deadline_ns:
            raise _DeadlineReachedError(estimate, self._round)
        return estimate

    def _predicted(self) -> PoseEstimate:
        """The estimate at the newest measurement, carried to now by the twists commanded since
        (`CommandHistory`: feedback read late would otherwise make the controller drive on where the
        base was, overshoot and oscillate; a 1 s lag never converged)."""
        measured = self.odometry.measured()
        now_ns = self.clock.now_ns()
        pose = self._sent.carried(measured.pose, measured.stamp_ns, now_ns)
        return measured._replace(stamp_ns=max(now_ns, measured.stamp_ns), pose=pose)

    def _translate(self, goal: Pose2D, deadline_ns: int) -> None:
        cfg = self.config
        dt = cfg.control_period_s
        estimate = self.odometry.poll(self._mode)
        speed = 0.0
        while True:
            dx, dy = goal.x - estimate.pose.x, goal.y - estimate.pose.y
            distance = math.hypot(dx, dy)
            if distance <= cfg.position_tolerance * 0.5:
                break
            # v = min(v_max, √(2·a·d)), slower near the goal, never below the base's dead band
            target = min(cfg.max_linear_speed, math.sqrt(2.0 * cfg.max_linear_accel * distance))
            if distance < cfg.approach_distance:
                target = min(target, cfg.approach_linear_speed)
            speed = max(_ramp(target, speed, cfg.max_linear_accel, dt), cfg.min_linear_speed)
            c, s = math.cos(estimate.pose.yaw), math.sin(estimate.pose.yaw)
            bx, by = c * dx + s * dy, -s * dx + c * dy  # goal direction in the body frame
            estimate = self._tick(BodyTwist(speed * bx / distance, speed * by / distance, 0.0), deadline_ns)
        self._settle(deadline_ns)

    def _rotate(self, goal: Pose2D, deadline_ns: int) -> None:
        cfg = self.config
        dt = cfg.control_period_s
        estimate = self.odometry.poll(self._mode)
        rate = 0.0
        while True:
            error = wrap_angle(goal.yaw - estimate.pose.yaw)
            if abs(error) <= cfg.yaw_tolerance * 0.5:
                break
            target = min(cfg.max_angular_speed, math.sqrt(2.0 * cfg.max_angular_accel * abs(error)))
            if abs(error) < cfg.approach_angle:
                target = min(target, cfg.approach_angular_speed)
            rate = max(_ramp(target, rate, cfg.max_angular_accel, dt), cfg.min_angular_speed)
            estimate = self._tick(BodyTwist(0.0, 0.0, math.copysign(rate, error)), deadline_ns)
        self._settle(deadline_ns)

    def _settle(self, deadline_ns: int) -> tuple[PoseEstimate, bool]:
        """Hold zero until the estimate is at rest (or it timed out), so the next phase starts still.

        At rest means slow enough on a wheel frame stamped after the first zero went out: a loaded
        machine reads frames late, and a standstill read from before the stop is where the base was,
        not where it stopped (on the shims under a CPU hog it then rolled 3.7 cm past a reset that
        called itself done). For the same reason the time to come to rest, `settle_timeout_s`, is
        counted on the frames' stamps; the clock only caps the wait for them to be read. At rest, the
        estimate returned is the one at the newest frame (no forecast past it: the base stands still).
        Returns that estimate and whether it was at rest.
        """
        cfg = self.config
        zero_from_ns = self.clock.now_ns()
        settle_ns = round(cfg.settle_timeout_s * 1e9)
        until_ns = zero_from_ns + settle_ns + round(cfg.max_feedback_lag_s * 1e9)
        settled_ns: int | None = None  # when the odometers had checked the pose, if that was waited for
        waited = False
        while True:
            estimate = self._tick(ZERO_BODY_TWIST, deadline_ns)
            newest_ns = self._newest_wheel_stamp_ns()
            t = estimate.twist
            at_rest = (
                math.hypot(t.vx, t.vy) < cfg.settle_linear_speed
                and abs(t.wz) < cfg.settle_angular_speed
                and newest_ns is not None
                and newest_ns >= zero_from_ns
            )
            timed_out = newest_ns is not None and newest_ns >= zero_from_ns + settle_ns
            # At rest, the base's own odometers may still correct the pose (the motion since their last
            # frame; frames lost in a stall): the estimate says where the base stopped once they have,
            # on a wheel frame read after that. Waited for within the settle time, then taken as it is.
            if settled_ns is None and at_rest:
                if self.base.odometry_settled(since_ns=zero_from_ns) and not waited:
                    return self.odometry.measured(), True
                waited = True
                if self.base.odometry_settled(since_ns=zero_from_ns) or timed_out:
                    settled_ns = self.clock.now_ns()
            if settled_ns is not None:
                if (newest_ns is not None and newest_ns >= settled_ns) or self.clock.now_ns() >= until_ns:
                    return self.odometry.measured(), True
            elif timed_out or self.clock.now_ns() >= until_ns:
                return estimate, False

    def _newest_wheel_stamp_ns(self) -> int | None:
        """The stamp of the base's newest wheel odometry, or None when it has none."""
        try:
            return self.base.wheel_odometry().stamp_ns
        except (DeviceTimeoutError, StaleDataError):
            return None


class _DeadlineReachedError(Exception):
    """Internal: unwinds the phase loops to `drive_to` when the time limit passes."""

    def __init__(self, estimate: PoseEstimate, rounds: int) -> None:
        super().__init__("deadline")
        self.estimate = estimate
        self.rounds = rounds
