"""Simulated odometry: wheel and T265 error models, a kinematic SE2 base and a stepped sim clock.

`WheelErrorModel.measure` is what a simulated base calls to turn its true body twist into what the
wheel encoders report; `SimulatedVisualOdometry` is a `PoseSource` that turns a truth callable into
T265-like samples (drift, scale loss when slow, jumps after in-place rotation, dropouts, confidence).
`KinematicBase` is a small `MobileBase` with the same `true_pose`/`true_twist`/`wheel_error` API as the
pybullet `SimBase`, so closed-loop tests run without the physics world.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from agent.base.interface import BaseLimits, MobileBase, WheelOdometry
from agent.base.ranger_kinematics import integrate_twist  # the driver's exact SE2 integrator
from agent.clock import Clock
from agent.errors import DeviceTimeoutError, StaleDataError
from agent.odometry.ekf import FusionConfig, FusionStats, OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.interface import PoseSource, VisualOdometrySample
from agent.odometry.modes import MotionMode, realisable_twist
from agent.odometry.return_to_start import (
    ResetConfig,
    ResetError,
    ResetResult,
    ReturnToStart,
    TrialStartBounds,
    TrialStartRefusedError,
    perturbed_goal,
    random_perturbation,
)
from agent.types import ZERO_BODY_TWIST, BodyTwist, Pose2D, wrap_angle

Truth = Callable[[], tuple[int, Pose2D, BodyTwist]]


class SteppedClock(Clock):
    """A simulated clock: `sleep` advances the registered simulation in fixed steps."""

    def __init__(self, step_s: float = 0.01, start_ns: int = 0) -> None:
        if step_s <= 0.0:
            raise ValueError(f"step_s = {step_s}: expected > 0")
        self.step_ns = round(step_s * 1e9)
        self._now_ns = start_ns
        self._steppers: list[Callable[[float], None]] = []
        self._debt_ns = 0

    def add_stepper(self, stepper: Callable[[float], None]) -> None:
        """`stepper(dt_s)` is called once per step, after time has advanced."""
        self._steppers.append(stepper)

    def now_ns(self) -> int:
        return self._now_ns

    def sleep(self, seconds: float) -> None:
        if seconds < 0.0:
            raise ValueError(f"cannot sleep {seconds} s")
        self._debt_ns += round(seconds * 1e9)
        while self._debt_ns >= self.step_ns:
            self._debt_ns -= self.step_ns
            self._now_ns += self.step_ns
            for stepper in self._steppers:
                stepper(self.step_ns * 1e-9)


# --- wheel odometry ---------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class WheelErrorParams:
    """Wheel-odometry errors of a 4WS base on indoor floors. Per-trial draws are Gaussian stds.

    Defaults: 1 % linear scale (tyre radius, load), 2 % on the lateral axis (parallel mode at large
    steering angles), 3 % yaw scale in spin (wheel scrub), a 0.3 deg/m heading creep while translating
    (steering misalignment), 2 % white noise per sample plus a small floor, and short slip events.
    """

    linear_scale_std: float = 0.01
    lateral_scale_std: float = 0.02
    yaw_scale_std: float = 0.03
    yaw_creep_per_m_std: float = 0.005  # rad of reported rotation per m travelled
    noise_relative_std: float = 0.02
    noise_linear_std: float = 0.002  # m/s
    noise_angular_std: float = 0.002  # rad/s
    slip_rate_per_s: float = 0.05  # slip events per second of motion
    slip_duration_s: float = 0.3
    slip_scale_std: float = 0.1  # fraction of linear speed misreported during a slip


class WheelErrorModel:
    """Turns the base's true body twist into the twist its encoders report."""

    def __init__(self, params: WheelErrorParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self.linear_scale = 1.0 + rng.normal(0.0, params.linear_scale_std)
        self.lateral_scale = 1.0 + rng.normal(0.0, params.lateral_scale_std)
        self.yaw_scale = 1.0 + rng.normal(0.0, params.yaw_scale_std)
        self.yaw_creep_per_m = rng.normal(0.0, params.yaw_creep_per_m_std)
        self._slip_left_s = 0.0
        self._slip_scale = 1.0

    def measure(self, true_twist: BodyTwist, dt_s: float) -> BodyTwist:
        """The encoder twist for `true_twist` held over the last `dt_s` seconds."""
        p, rng = self.params, self._rng
        speed = math.hypot(true_twist.vx, true_twist.vy)
        moving = speed > 1e-4 or abs(true_twist.wz) > 1e-4
        if self._slip_left_s > 0.0:
            self._slip_left_s -= dt_s
        elif moving and rng.random() < p.slip_rate_per_s * dt_s:
            self._slip_left_s = p.slip_duration_s
            self._slip_scale = 1.0 + rng.normal(0.0, p.slip_scale_std)
        slip = self._slip_scale if self._slip_left_s > 0.0 else 1.0
        if not moving:
            return ZERO_BODY_TWIST  # encoders read exactly zero at rest
        vx = true_twist.vx * self.linear_scale * slip
        vy = true_twist.vy * self.lateral_scale * slip
        wz = true_twist.wz * self.yaw_scale + self.yaw_creep_per_m * speed
        return BodyTwist(
            vx + rng.normal(0.0, p.noise_linear_std + p.noise_relative_std * abs(vx)),
            vy + rng.normal(0.0, p.noise_linear_std + p.noise_relative_std * abs(vy)),
            wz + rng.normal(0.0, p.noise_angular_std + p.noise_relative_std * abs(wz)),
        )


# --- kinematic base ---------------------------------------------------------------------------------


class KinematicBase(MobileBase):
    """An SE2 base that follows its command under acceleration limits, stepped by a `SteppedClock`.

    Like the Ranger it drives one motion mode per command (`ranger_modes=True`: the twist is reduced
    to what the mode realises), stops when not refreshed for `watchdog_s`, and reports wheel odometry
    every `odom_period_s` integrated from `wheel_error.measure(...)`. With `feedback_lag_s` each
    report reaches the reader that much later, stamped when it was made, as a driver draining a receive
    backlog on a loaded machine reads its frames (commands still act at once).
    """

    def __init__(
        self,
        clock: SteppedClock,
        *,
        limits: BaseLimits | None = None,
        wheel_error: WheelErrorModel | None = None,
        start_pose: Pose2D = Pose2D(0.0, 0.0, 0.0),  # noqa: B008 (an immutable NamedTuple)
        odom_period_s: float = 0.02,
        watchdog_s: float = 0.5,
        ranger_modes: bool = True,
        feedback_lag_s: float = 0.0,
    ) -> None:
        super().__init__(limits=limits or BaseLimits())
        if not (math.isfinite(feedback_lag_s) and feedback_lag_s >= 0.0):
            raise ValueError(f"feedback_lag_s = {feedback_lag_s!r}: expected a finite number >= 0")
        self.clock = clock
        self.feedback_lag_ns = round(feedback_lag_s * 1e9)
        self._in_flight: deque[WheelOdometry] = deque()  # made, not yet readable (`feedback_lag_s`)
        self.wheel_error = wheel_error
        self.odom_period_s = odom_period_s
        self.watchdog_s = watchdog_s
        self.ranger_modes = ranger_modes
        self._pose = start_pose
        self._twist = ZERO_BODY_TWIST
        self._target = ZERO_BODY_TWIST
        self._last_command_ns = clock.now_ns()
        self._odom_pose = Pose2D(0.0, 0.0, 0.0)
        self._odom_twist = ZERO_BODY_TWIST
        self._odom: WheelOdometry | None = None
        self._since_odom_s = 0.0
        clock.add_stepper(self._step)

    def true_pose(self) -> Pose2D:
        return self._pose

    def true_twist(self) -> BodyTwist:
        return self._twist

    def truth(self) -> tuple[int, Pose2D, BodyTwist]:
        """`(stamp_ns, pose in world, body twist)`: the truth callable a simulated VO source reads."""
        return self.clock.now_ns(), self._pose, self._twist

    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        self._target = realisable_twist(twist) if self.ranger_modes else twist
        self._last_command_ns = self.clock.now_ns()
        return self._target

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        self._deliver()
        odom = self._odom
        if odom is None:
            raise DeviceTimeoutError("no wheel odometry yet")
        if max_age_s is not None and (self.clock.now_ns() - odom.stamp_ns) * 1e-9 > max_age_s:
            raise StaleDataError(f"wheel odometry older than {max_age_s} s")
        return odom

    def _step(self, dt_s: float) -> None:
        if (self.clock.now_ns() - self._last_command_ns) * 1e-9 > self.watchdog_s:
            self._target = ZERO_BODY_TWIST
        lim = self.limits
        dv = lim.max_linear_accel * dt_s
        dw = lim.max_angular_accel * dt_s
        ex, ey = self._target.vx - self._twist.vx, self._target.vy - self._twist.vy
        norm = math.hypot(ex, ey)
        scale = min(1.0, dv / norm) if norm > 0.0 else 1.0
        ew = max(-dw, min(dw, self._target.wz - self._twist.wz))
        new = BodyTwist(self._twist.vx + ex * scale, self._twist.vy + ey * scale, self._twist.wz + ew)
        # integrate with the mean of old and new twist over the step (trapezoid)
        mean = BodyTwist(
            (new.vx + self._twist.vx) / 2, (new.vy + self._twist.vy) / 2, (new.wz + self._twist.wz) / 2
        )
        self._pose = integrate_twist(self._pose, mean, dt_s)
        self._twist = new
        measured = self.wheel_error.measure(mean, dt_s) if self.wheel_error is not None else mean
        self._odom_pose = integrate_twist(self._odom_pose, measured, dt_s)
        self._odom_twist = measured
        self._since_odom_s += dt_s
        if self._since_odom_s + 1e-9 >= self.odom_period_s:
            self._since_odom_s = 0.0
            self._in_flight.append(WheelOdometry(self.clock.now_ns(), self._odom_pose, self._odom_twist))
            self._deliver()

    def _deliver(self) -> None:
        """The reports made at least `feedback_lag_s` ago become readable; the newest is `_odom`."""
        readable_ns = self.clock.now_ns() - self.feedback_lag_ns
        while self._in_flight and self._in_flight[0].stamp_ns <= readable_ns:
            self._odom = self._in_flight.popleft()


# --- T265 -------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class VisualOdometryErrorParams:
    """T265-like errors. Defaults are within what users report for the T265 indoors.

    Drift: 0.5 % per-trial scale, a position random walk of 0.5 cm/√m, yaw 0.1 deg/√rad plus a gyro
    bias of 0.2 deg/min; translation under-read by up to 15 % below 8 cm/s (scale loss when slow);
    after an in-place rotation of more than 1 rad a 30 % chance of a jump (5 cm, 1 deg std); dropouts
    about once a minute for 0.5-3 s, half silent (no samples) and half at confidence 0, after which
    half restart the frame at the origin; confidence 1 for 0.5 s after recovery, 2 when spinning fast.
    """

    period_s: float = 0.02  # the T265 gives 200 Hz; 50 Hz is enough for the filter and cheaper
    scale_std: float = 0.005
    drift_xy_per_sqrt_m: float = 0.005
    drift_yaw_per_sqrt_rad: float = 0.002
    yaw_bias_std: float = 6e-5  # rad/s
    slow_speed: float = 0.08  # m/s
    slow_scale_loss: float = 0.15
    noise_xy_std: float = 0.002  # white, per sample
    noise_yaw_std: float = 0.001
    noise_linear_velocity_std: float = 0.01
    noise_angular_velocity_std: float = 0.01
    jump_min_rotation_rad: float = 1.0
    jump_probability: float = 0.3
    jump_xy_std: float = 0.05
    jump_yaw_std: float = 0.02
    dropout_rate_per_s: float = 1.0 / 60.0
    dropout_min_s: float = 0.5
    dropout_max_s: float = 3.0
    dropout_silent_probability: float = 0.5
    restart_probability: float = 0.5
    recovery_low_confidence_s: float = 0.5
    fast_rotation: float = 1.5  # rad/s: confidence 2 above this


class SimulatedVisualOdometry(PoseSource):
    """A T265 `PoseSource` driven by a truth callable; errors evolve with the true motion between polls.

    Samples are produced when polled, at most one per `period_s`; the base pose in the VO frame.
    """

    def __init__(self, truth: Truth, params: VisualOdometryErrorParams, rng: np.random.Generator) -> None:
        self.truth = truth
        self.params = params
        self._rng = rng
        self.scale = 1.0 + rng.normal(0.0, params.scale_std)
        self.yaw_bias = rng.normal(0.0, params.yaw_bias_std)
        self._vo_pose = Pose2D(0.0, 0.0, 0.0)
        self._last_truth: tuple[int, Pose2D] | None = None
        self._latest: VisualOdometrySample | None = None
        self._in_place_rotation = 0.0
        self._dropout_until_ns = -1
        self._dropout_silent = False
        self._low_until_ns = -1
        self._restart_on_recovery = False
        self.jumps = 0
        self.dropouts = 0
        self.restarts = 0

    def _open(self) -> None:
        self._poll()

    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        self._require_open()
        now_ns = self._poll()
        sample = self._latest
        if sample is None:
            raise DeviceTimeoutError("no T265 sample yet")
        if max_age_s is not None and (now_ns - sample.stamp_ns) * 1e-9 > max_age_s:
            raise StaleDataError(f"T265 sample older than {max_age_s} s")
        return sample

    def _poll(self) -> int:
        stamp_ns, pose, twist = self.truth()
        if self._last_truth is None:
            self._last_truth = (stamp_ns, pose)
            self._emit(stamp_ns, twist)
            return stamp_ns
        last_ns, last_pose = self._last_truth
        dt = (stamp_ns - last_ns) * 1e-9
        if dt < self.params.period_s - 1e-9:
            return stamp_ns
        self._advance(pose.relative_to(last_pose), twist, dt, stamp_ns)
        self._last_truth = (stamp_ns, pose)
        self._emit(stamp_ns, twist)
        return stamp_ns

    def _advance(self, delta: Pose2D, twist: BodyTwist, dt: float, stamp_ns: int) -> None:
        p, rng = self.params, self._rng
        distance = math.hypot(delta.x, delta.y)
        speed = distance / dt if dt > 0.0 else 0.0
        slow = max(0.0, 1.0 - speed / p.slow_speed) if p.slow_speed > 0.0 else 0.0
        k = self.scale * (1.0 - p.slow_scale_loss * slow)  # reported/true translation
        step = Pose2D(
            delta.x * k + rng.normal(0.0, p.drift_xy_per_sqrt_m * math.sqrt(distance)),
            delta.y * k + rng.normal(0.0, p.drift_xy_per_sqrt_m * math.sqrt(distance)),
            delta.yaw
            + self.yaw_bias * dt
            + rng.normal(0.0, p.drift_yaw_per_sqrt_rad * math.sqrt(abs(delta.yaw))),
        )
        self._vo_pose = self._vo_pose.compose(step)
        # a relocalisation jump when an in-place rotation ends
        if speed < 0.02 and abs(twist.wz) > 0.1:
            self._in_place_rotation += abs(delta.yaw)
        elif abs(twist.wz) < 0.05:
            if self._in_place_rotation > p.jump_min_rotation_rad and rng.random() < p.jump_probability:
                jump = Pose2D(
                    rng.normal(0.0, p.jump_xy_std),
                    rng.normal(0.0, p.jump_xy_std),
                    rng.normal(0.0, p.jump_yaw_std),
                )
                self._vo_pose = self._vo_pose.compose(jump)
                self.jumps += 1
            self._in_place_rotation = 0.0
        # dropouts
        if stamp_ns >= self._dropout_until_ns and rng.random() < p.dropout_rate_per_s * dt:
            self._dropout_until_ns = stamp_ns + round(rng.uniform(p.dropout_min_s, p.dropout_max_s) * 1e9)
            self._dropout_silent = bool(rng.random() < p.dropout_silent_probability)
            self._restart_on_recovery = bool(rng.random() < p.restart_probability)
            self.dropouts += 1

    def _emit(self, stamp_ns: int, twist: BodyTwist) -> None:
        p, rng = self.params, self._rng
        if stamp_ns < self._dropout_until_ns:
            if not self._dropout_silent:
                self._latest = VisualOdometrySample(stamp_ns, self._noisy_pose(), None, 0)
            self._low_until_ns = self._dropout_until_ns + round(p.recovery_low_confidence_s * 1e9)
            return
        if self._restart_on_recovery:
            self._vo_pose = Pose2D(0.0, 0.0, 0.0)  # the T265 restarts its frame where it is
            self._restart_on_recovery = False
            self.restarts += 1
        if stamp_ns < self._low_until_ns:
            confidence = 1
        elif abs(twist.wz) > p.fast_rotation:
            confidence = 2
        else:
            confidence = 3
        speed_scale = self.scale * (
            1.0 - p.slow_scale_loss * max(0.0, 1.0 - math.hypot(twist.vx, twist.vy) / p.slow_speed)
        )
        vo_twist = BodyTwist(
            twist.vx * speed_scale + rng.normal(0.0, p.noise_linear_velocity_std),
            twist.vy * speed_scale + rng.normal(0.0, p.noise_linear_velocity_std),
            twist.wz + rng.normal(0.0, p.noise_angular_velocity_std),
        )
        self._latest = VisualOdometrySample(stamp_ns, self._noisy_pose(), vo_twist, confidence)

    def _noisy_pose(self) -> Pose2D:
        p, rng = self.params, self._rng
        v = self._vo_pose
        return Pose2D(
            v.x + rng.normal(0.0, p.noise_xy_std),
            v.y + rng.normal(0.0, p.noise_xy_std),
            wrap_angle(v.yaw + rng.normal(0.0, p.noise_yaw_std)),
        )


# --- a simulated trial and its reset ----------------------------------------------------------------

Sources = Literal["wheel", "vo", "fused"]


@dataclass(frozen=True, kw_only=True)
class ResetTrialSpec:
    """The motion of one simulated episode before the reset (ranges sampled per seed)."""

    approach_distance_m: tuple[float, float] = (0.5, 1.5)
    approach_turn_rad: tuple[float, float] = (0.3, 1.8)  # magnitude; sign random
    open_distance_m: tuple[float, float] = (0.2, 0.5)  # backwards, while pulling a door
    open_speed_m_s: tuple[float, float] = (0.03, 0.08)
    perturbation_xy_m: float = 0.05
    perturbation_yaw_rad: float = 0.087  # 5 deg


class ResetTrialOutcome(NamedTuple):
    """The true error after a reset (the truth only the simulation knows) and what the robot reported."""

    true_error: Pose2D  # true final pose in the true goal's frame
    result: ResetResult | None  # None when the reset raised
    failure: str | None
    fusion_stats: FusionStats
    vo_jumps: int
    vo_dropouts: int

    @property
    def position_error(self) -> float:
        return math.hypot(self.true_error.x, self.true_error.y)

    @property
    def yaw_error(self) -> float:
        return abs(self.true_error.yaw)


def run_reset_trial(
    seed: int,
    sources: Sources = "fused",
    *,
    spec: ResetTrialSpec | None = None,
    fusion: FusionConfig | None = None,
    reset: ResetConfig | None = None,
    bounds: TrialStartBounds | None = None,
    wheel_params: WheelErrorParams | None = None,
    vo_params: VisualOdometryErrorParams | None = None,
) -> ResetTrialOutcome:
    """One episode (approach, turn, slow pull back) then a reset to the perturbed start, on a kinematic base.

    The reset is `ReturnToStart.reset` with the trial gate; a refusal is reported in `failure` with
    the true error where the base ended.

    The error models are drawn from `seed` independently of `sources`, so the three configurations
    of one seed face the same wheel and VO errors.
    """
    spec = spec or ResetTrialSpec()
    reset = reset or ResetConfig()
    bounds = bounds or TrialStartBounds()
    streams = np.random.SeedSequence(seed).spawn(3)
    wheel_rng, vo_rng, task_rng = (np.random.default_rng(s) for s in streams)
    clock = SteppedClock(step_s=0.01)
    wheel = WheelErrorModel(wheel_params or WheelErrorParams(), wheel_rng)
    base = KinematicBase(clock, wheel_error=wheel).open()
    vo = SimulatedVisualOdometry(base.truth, vo_params or VisualOdometryErrorParams(), vo_rng).open()
    odometry_filter = OdometryFilter(fusion or FusionConfig())
    odometry = FusedOdometry(
        odometry_filter,
        clock,
        base=None if sources == "vo" else base,
        vo=None if sources == "wheel" else vo,
        start_pose=base.true_pose(),
    )
    controller = ReturnToStart(base, odometry, clock, reset)
    try:
        for _ in range(25):  # half a second at rest: the VO frame is anchored
            base.set_twist(ZERO_BODY_TWIST)
            clock.sleep(reset.control_period_s)
            start = odometry.poll(MotionMode.STOPPED)
        true_start = base.true_pose()
        # the episode: approach the object, turn to it, pull the door open slowly backwards
        direction = task_rng.uniform(-math.pi, math.pi)
        distance = task_rng.uniform(*spec.approach_distance_m)
        turn = task_rng.uniform(*spec.approach_turn_rad) * task_rng.choice([-1.0, 1.0])
        approach = Pose2D(distance * math.cos(direction), distance * math.sin(direction), turn)
        perturbation = random_perturbation(task_rng, spec.perturbation_xy_m, spec.perturbation_yaw_rad)
        controller.drive_to(start.pose.compose(approach))
        open_distance = task_rng.uniform(*spec.open_distance_m)
        open_speed = task_rng.uniform(*spec.open_speed_m_s)
        for _ in range(round(open_distance / open_speed / reset.control_period_s)):
            base.set_twist(BodyTwist(-open_speed, 0.0, 0.0))
            clock.sleep(reset.control_period_s)
            odometry.poll(MotionMode.ACKERMANN)
        result: ResetResult | None = controller.reset(perturbed_goal(start.pose, perturbation), bounds)
        failure = None
    except (ResetError, TrialStartRefusedError) as err:
        result, failure = err.result, f"{type(err).__name__}: {err}"
    finally:
        vo.close()
        base.close()
    true_goal = perturbed_goal(true_start, perturbation)
    return ResetTrialOutcome(
        base.true_pose().relative_to(true_goal), result, failure, odometry_filter.stats, vo.jumps, vo.dropouts
    )
