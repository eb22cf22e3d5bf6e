"""The odometry fusion filter: an EKF over the base pose, its body twist and the T265-to-odom alignment.

State (shape (9,), SI units), in the `odom` frame (where the filter was started):

    x = [px, py, yaw,  vx, vy, wz,  ax, ay, ayaw]
         pose in odom   body twist   T_odom_vo: the VO frame's origin in odom

The T265 reports the base pose in its own frame (`vo`), which it may restart after losing tracking, so
the alignment is a state: anchored from the current estimate when VO (re)appears, and random-walking
with motion to model VO drift. A VO pose measures `T_odom_vo⁻¹ ⊕ pose`; wheel odometry measures the
body twist, with the components the motion mode fixes at zero as tight zero measurements.

`EKFArrays` holds the arrays under filterpy's names (x, P, F, Q, K, y, S, SI, x_prior, P_prior,
x_post, P_post); predict and update are written here with preallocated numpy, so that each update
is gated on its Mahalanobis distance before it touches the state (filterpy's `update` has no gate),
with the measurement Jacobians written out beside their equations. filterpy itself is not imported:
it pulls in scipy.linalg and scipy.stats (45 MiB on the robot) for arrays this module fills itself;
tests/odometry/test_fusion_reference.py checks an update against filterpy's.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from agent.odometry.interface import VisualOdometrySample
from agent.odometry.modes import MotionMode
from agent.ranges import bounded, check_ranges, positive
from agent.types import BodyTwist, Pose2D, wrap_angle

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

DIM_X = 9
POSE = slice(0, 3)  # px, py, yaw
TWIST = slice(3, 6)  # vx, vy, wz
ANCHOR = slice(6, 9)  # T_odom_vo
YAW, AYAW = 2, 8
ORIGIN = Pose2D(0.0, 0.0, 0.0)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


_VO = "the T265 streams at 200 Hz: seconds without a pose is a lost stream"


@dataclass(frozen=True, kw_only=True)
class FusionConfig:
    """Noise model of the fusion filter. Standard deviations in SI units (m, rad, m/s, rad/s).

    Drift terms are random walks whose variance grows with the distance (or rotation) travelled:
    `*_per_sqrt_m` is the standard deviation after 1 m, `*_per_sqrt_rad` after 1 rad.
    """

    # Process model: constant body twist driven by white body accelerations.
    accel_std_linear: float = 1.0  # m/s², each body axis
    accel_std_angular: float = 2.0  # rad/s²
    # Wheel odometry errors are not white (scale error, slip): a pose random walk with motion.
    wheel_drift_xy_per_sqrt_m: float = 0.02
    wheel_drift_yaw_per_sqrt_rad: float = 0.04
    # VO drift: the alignment random-walks with motion, faster when moving slowly (T265 scale loss).
    vo_drift_xy_per_sqrt_m: float = 0.01
    vo_drift_yaw_per_sqrt_rad: float = 0.005
    # m/s: below this the VO drift uses the slow value
    vo_slow_speed: float = bounded(0.1, 0.0, 1.5, "m/s", "the Ranger Mini 2's ceiling (BaseLimits)")
    vo_slow_drift_xy_per_sqrt_m: float = 0.04
    # longer gaps are integrated in steps of at most this
    max_predict_step_s: float = positive(0.05, 0.5, "s", "a step of the process model, not a gap")

    initial_xy_std: float = 0.001
    initial_yaw_std: float = 0.001
    initial_twist_std: float = 0.05

    # Wheel odometry (body twist from the base driver).
    wheel_linear_std: float = 0.01  # m/s
    wheel_angular_std: float = 0.01  # rad/s
    wheel_relative_std: float = 0.03  # extra std as a fraction of the measured speed
    wheel_known_zero_linear_std: float = 0.003  # m/s: a component the mode fixes at zero
    wheel_known_zero_angular_std: float = 0.003  # rad/s
    wheel_derived_angular_std: float = 0.05  # rad/s: Ackermann wz computed from steering

    # T265 (already in the base frame: the source applies the camera extrinsics).
    vo_xy_std: float = 0.005  # m
    vo_yaw_std: float = 0.003  # rad
    vo_linear_velocity_std: float = 0.03  # m/s
    vo_angular_velocity_std: float = 0.03  # rad/s
    vo_min_confidence: int = 2  # librealsense tracker_confidence: 0 failed, 1 low, 2 medium, 3 high
    vo_medium_confidence_std_scale: float = 3.0  # stds multiplied by this at confidence 2
    vo_timeout_s: float = positive(0.5, 10.0, "s", _VO)  # no sample for longer: the stream is lost
    # VO poses rejected for this long: the T265 jumped; re-anchor
    vo_reanchor_after_s: float = bounded(1.0, 0.0, 30.0, "s", _VO)
    # After a gap (stream loss, confidence 0) the T265 may or may not have restarted its frame: keep the
    # old alignment when the first sample passes the gate through it, else re-anchor.
    vo_keep_consistent_frame: bool = True

    gate_probability: float = 0.999  # chi² quantile of the Mahalanobis gate (per update)

    def __post_init__(self) -> None:
        check_ranges(self)
        for f in fields(self):  # every float field (an int given for one is checked too)
            value = getattr(self, f.name)
            is_float_field = f.type in ("float", float)
            if is_float_field and not (_is_number(value) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{f.name} = {value!r}: expected a finite number >= 0")
        for name in ("max_predict_step_s", "vo_timeout_s", "initial_xy_std", "initial_yaw_std"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected > 0")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability = {self.gate_probability!r}: expected in (0, 1)")
        if not 0 <= self.vo_min_confidence <= 3:
            raise ValueError(f"vo_min_confidence = {self.vo_min_confidence!r}: expected 0..3")


class Outcome(enum.Enum):
    """What an update did with its measurement."""

    FUSED = "fused"
    REJECTED = "rejected"  # failed the Mahalanobis gate
    LOW_CONFIDENCE = "low_confidence"  # T265 tracker confidence below the minimum
    ANCHORED = "anchored"  # first VO pose after a gap: used to align the frames, not as information
    DUPLICATE = "duplicate"  # a VO sample already seen


@dataclass
class FusionStats:
    """Counters since the filter was made (or `reset`)."""

    predictions: int = 0
    wheel_fused: int = 0
    wheel_rejected: int = 0
    vo_pose_fused: int = 0
    vo_pose_rejected: int = 0
    vo_twist_fused: int = 0
    vo_twist_rejected: int = 0
    vo_low_confidence: int = 0
    vo_anchors: int = 0  # alignments: first sample, recoveries and re-anchors after jumps
    vo_jump_reanchors: int = 0
    vo_frames_kept: int = 0  # gaps after which the T265 was still in its old frame
    vo_losses: int = 0
    vo_recoveries: int = 0
    odometry_increments: int = 0  # gaps bridged with the base's integrated pose
    late_measurements: int = 0  # stamped before the filter time; applied at the filter time
    vo_non_finite: int = 0  # VO samples with a NaN or infinite value, dropped


def _finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


class PoseEstimate(NamedTuple):
    """The filter's estimate at `stamp_ns`: pose in odom, body twist, and the 3x3 pose covariance."""

    stamp_ns: int
    pose: Pose2D
    twist: BodyTwist
    covariance: FloatArray  # (3, 3) over (px m, py m, yaw rad)
    vo_tracking: bool  # a VO frame is anchored and the stream is alive

    @property
    def xy_std(self) -> float:
        """Standard deviation along the worst horizontal axis, m."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.covariance[:2, :2])[-1]), 0.0))

    @property
    def yaw_std(self) -> float:
        return math.sqrt(max(float(self.covariance[2, 2]), 0.0))


def chi2_quantile(p: float, *, df: int) -> float:
    """The χ²(df) quantile at `p`, as `scipy.stats.chi2.ppf(p, df)` computes it (`2·P⁻¹(df/2, p)`, the
    inverse regularised lower incomplete gamma function), from scipy.special alone: scipy.stats costs
    45 MiB more to import, for this one number."""
    # Imported here: reading the config (`owmm --help`, `owmm config check`) needs no scipy.
    from scipy.special import gammaincinv  # noqa: PLC0415

    return float(2.0 * gammaincinv(df / 2.0, p))


class EKFArrays:
    """The EKF's arrays under filterpy's `ExtendedKalmanFilter` names, shapes and initial values; the
    filter writes x, P, F, Q and the priors and posteriors itself (`OdometryFilter.reset`)."""

    def __init__(self, *, dim_x: int, dim_z: int) -> None:
        self.x: FloatArray = np.zeros((dim_x, 1))
        self.P: FloatArray = np.eye(dim_x)
        self.F: FloatArray = np.eye(dim_x)
        self.Q: FloatArray = np.eye(dim_x)
        self.R: FloatArray = np.eye(dim_z)
        # the last accepted update's gain, residual, innovation covariance and its inverse
        self.K: npt.NDArray[np.floating[Any]] = np.zeros((dim_x, dim_z))
        self.y: npt.NDArray[np.floating[Any]] = np.zeros((dim_z, 1))
        self.S: npt.NDArray[np.floating[Any]] = np.zeros((dim_z, dim_z))
        self.SI: npt.NDArray[np.floating[Any]] = np.zeros((dim_z, dim_z))
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()


class OdometryFilter:
    """EKF fusing wheel odometry (body twist) with T265 poses and twists; see the module docstring.

    Not thread-safe: one caller feeds it (the odometry loop or the reset controller).
    """

    def __init__(self, config: FusionConfig, *, pose: Pose2D = ORIGIN, stamp_ns: int = 0):
        self.config = config
        self.kf = EKFArrays(dim_x=DIM_X, dim_z=3)
        self._gate_d2 = chi2_quantile(config.gate_probability, df=3)
        self._I = np.eye(DIM_X)
        self._Gamma = np.zeros((DIM_X, 3))  # maps body accelerations into the state over one step
        self._Qa = np.diag([config.accel_std_linear**2] * 2 + [config.accel_std_angular**2])
        self._H_twist = np.zeros((3, DIM_X))
        self._H_twist[:, TWIST] = np.eye(3)
        self._H_pose = np.zeros((3, DIM_X))
        self._tmp = np.zeros((DIM_X, DIM_X))
        self.reset(pose, stamp_ns)

    # --- state ----------------------------------------------------------------------------------

    @property
    def x(self) -> FloatArray:
        """State, shape (9,); see the module docstring."""
        x: FloatArray = self.kf.x
        return x

    @property
    def P(self) -> FloatArray:  # noqa: N802 (the textbook symbol)
        """State covariance, shape (9, 9)."""
        P: FloatArray = self.kf.P
        return P

    def reset(self, pose: Pose2D, stamp_ns: int) -> None:
        """Start again at `pose` (in odom) at `stamp_ns`, at rest, with no VO frame anchored."""
        c = self.config
        self.kf.x = np.zeros(DIM_X)
        self.kf.x[POSE] = pose
        self.kf.P = np.diag(
            [c.initial_xy_std**2] * 2 + [c.initial_yaw_std**2] + [c.initial_twist_std**2] * 3 + [1.0] * 3
        )
        self.kf.F = np.eye(DIM_X)
        self.kf.Q = np.zeros((DIM_X, DIM_X))
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()
        self.kf.x_post, self.kf.P_post = self.kf.x.copy(), self.kf.P.copy()
        self.stamp_ns = stamp_ns
        self.stats = FusionStats()
        self._vo_anchored = False
        self._vo_frame_suspect = False
        self._vo_lost = False
        self._last_vo_stamp_ns: int | None = None
        self._vo_rejected_since_ns: int | None = None

    @property
    def vo_tracking(self) -> bool:
        return self._vo_anchored and not self._vo_lost and not self._vo_frame_suspect

    def estimate(self) -> PoseEstimate:
        x = self.x
        return PoseEstimate(
            self.stamp_ns,
            Pose2D(float(x[0]), float(x[1]), float(x[2])),
            BodyTwist(float(x[3]), float(x[4]), float(x[5])),
            self.P[POSE, POSE].copy(),
            self.vo_tracking,
        )

    # --- predict --------------------------------------------------------------------------------

    def predict_to(self, stamp_ns: int) -> None:
        """Advance the state to `stamp_ns` in steps of at most `max_predict_step_s`; never backwards."""
        dt = (stamp_ns - self.stamp_ns) * 1e-9
        while dt > 0.0:
            step = min(dt, self.config.max_predict_step_s)
            self.predict(step)
            dt -= step
        self.stamp_ns = max(self.stamp_ns, stamp_ns)

    def forecast(self, stamp_ns: int) -> PoseEstimate:
        """The estimate predicted to `stamp_ns`, leaving the filter where its last measurement left it.

        Polls ask for the pose at the clock's now, past the newest measurement. Committing that
        prediction would move the filter's time past measurements that are merely late (wheel frames
        read from a backlog on a loaded machine): they would then be applied at the filter's time, and
        the constant-twist prediction over the lag, whose pose covariance grows with the cube of the
        time, would stay in the state (0.09 rad yaw std at a trial gate in a loaded guest).
        """
        kf = self.kf
        saved = (kf.x.copy(), kf.P.copy(), kf.x_prior.copy(), kf.P_prior.copy())
        stamp, predictions = self.stamp_ns, self.stats.predictions
        self.predict_to(stamp_ns)
        ahead = self.estimate()
        kf.x[:], kf.P[:], kf.x_prior[:], kf.P_prior[:] = saved
        self.stamp_ns, self.stats.predictions = stamp, predictions
        return ahead

    def predict(self, dt: float) -> None:
        """One EKF prediction over `dt` s (does not move `stamp_ns`; `predict_to` does)."""
        cfg, kf = self.config, self.kf
        x, P, F, Q, G = kf.x, kf.P, kf.F, kf.Q, self._Gamma
        yaw, vx, vy, wz = x[2], x[3], x[4], x[5]
        c, s = math.cos(yaw), math.sin(yaw)

        # F = ∂f/∂x of the omni model: ṗ = R(yaw)·v_body, yaẇ = wz, twist and alignment constant
        F[0, 2] = (-s * vx - c * vy) * dt
        F[0, 3], F[0, 4] = c * dt, -s * dt
        F[1, 2] = (c * vx - s * vy) * dt
        F[1, 3], F[1, 4] = s * dt, c * dt
        F[2, 5] = dt

        # x = f(x): exact for constant twist to first order in dt
        x[0] += (c * vx - s * vy) * dt
        x[1] += (s * vx + c * vy) * dt
        x[2] = wrap_angle(yaw + wz * dt)

        # Q = Γ Qa Γᵀ: body accelerations held over dt (filterpy's piecewise white noise), plus drift
        G[0, 0], G[0, 1] = c * dt * dt / 2, -s * dt * dt / 2
        G[1, 0], G[1, 1] = s * dt * dt / 2, c * dt * dt / 2
        G[2, 2] = dt * dt / 2
        G[3, 0] = G[4, 1] = G[5, 2] = dt
        np.matmul(G @ self._Qa, G.T, out=Q)
        distance = math.hypot(vx, vy) * dt
        rotation = abs(wz) * dt
        Q[0, 0] += cfg.wheel_drift_xy_per_sqrt_m**2 * distance  # var grows with distance travelled
        Q[1, 1] += cfg.wheel_drift_xy_per_sqrt_m**2 * distance
        Q[2, 2] += cfg.wheel_drift_yaw_per_sqrt_rad**2 * rotation
        slow = math.hypot(vx, vy) < cfg.vo_slow_speed
        vo_xy = cfg.vo_slow_drift_xy_per_sqrt_m if slow else cfg.vo_drift_xy_per_sqrt_m
        Q[6, 6] += vo_xy**2 * distance
        Q[7, 7] += vo_xy**2 * distance
        Q[8, 8] += cfg.vo_drift_yaw_per_sqrt_rad**2 * rotation

        # P = F P Fᵀ + Q
        np.matmul(F, P, out=self._tmp)
        np.matmul(self._tmp, F.T, out=P)
        P += Q
        np.copyto(kf.x_prior, x)
        np.copyto(kf.P_prior, P)
        self.stats.predictions += 1

    def apply_odometry_increment(self, stamp_ns: int, delta: Pose2D) -> None:
        """Move the pose by a wheel-odometry increment `delta` (body frame at the start), up to `stamp_ns`.

        For gaps in which nobody polled (a primitive drove the base): the base driver's integrated
        pose moved by `delta`, which replaces the constant-twist prediction over the gap. Motion model
        x_pose = x_pose ⊕ delta, with F = ∂/∂x_pose and the drift random walks of that distance and
        rotation as Q. The twist random-walks over the gap as in `predict` (σ = accel std × gap), so
        after seconds the next twist update sets it, instead of being gated out against a stale one.
        """
        cfg, kf = self.config, self.kf
        x, P, F, Q = kf.x, kf.P, kf.F, kf.Q
        yaw = float(x[2])
        c, s = math.cos(yaw), math.sin(yaw)
        F[:] = self._I
        F[0, 2] = -s * delta.x - c * delta.y  # ∂(p ⊕ δ)_x / ∂yaw
        F[1, 2] = c * delta.x - s * delta.y
        x[0] += c * delta.x - s * delta.y
        x[1] += s * delta.x + c * delta.y
        x[2] = wrap_angle(yaw + delta.yaw)
        distance, rotation = math.hypot(delta.x, delta.y), abs(delta.yaw)
        Q[:] = 0.0
        Q[0, 0] = Q[1, 1] = cfg.wheel_drift_xy_per_sqrt_m**2 * distance
        Q[2, 2] = cfg.wheel_drift_yaw_per_sqrt_rad**2 * rotation
        gap_s = max(0.0, (stamp_ns - self.stamp_ns) * 1e-9)
        Q[3, 3] = Q[4, 4] = (cfg.accel_std_linear * gap_s) ** 2  # var of v after gap_s of white accel
        Q[5, 5] = (cfg.accel_std_angular * gap_s) ** 2
        Q[6, 6] = Q[7, 7] = cfg.vo_slow_drift_xy_per_sqrt_m**2 * distance  # speed unknown: the slow value
        Q[8, 8] = cfg.vo_drift_yaw_per_sqrt_rad**2 * rotation
        np.matmul(F, P, out=self._tmp)
        np.matmul(self._tmp, F.T, out=P)
        P += Q  # P = F P Fᵀ + Q
        self.stamp_ns = max(self.stamp_ns, stamp_ns)
        self.stats.odometry_increments += 1

    # --- update ---------------------------------------------------------------------------------

    def _update(
        self, z: FloatArray, hx: FloatArray, H: FloatArray, R: FloatArray, yaw_row: int | None
    ) -> bool:
        """Gated EKF update with measurement `z` (3,), prediction `hx` = h(x), Jacobian `H` (3, 9).

        Returns False (state untouched) when the Mahalanobis distance fails the gate.
        """
        kf = self.kf
        x, P = kf.x, kf.P
        y = z - hx  # y = z - h(x)
        if yaw_row is not None:
            y[yaw_row] = wrap_angle(float(y[yaw_row]))
        PHT = P @ H.T
        S = H @ PHT + R  # S = H P Hᵀ + R
        SI = np.linalg.inv(S)
        d2 = float(y @ SI @ y)  # Mahalanobis distance², χ²(3) when the model holds
        if not d2 <= self._gate_d2:  # written so that a NaN measurement fails the gate too
            return False
        K = PHT @ SI  # K = P Hᵀ S⁻¹
        x += K @ y  # x = x + K y
        x[YAW] = wrap_angle(float(x[YAW]))
        x[AYAW] = wrap_angle(float(x[AYAW]))
        I_KH = self._I - K @ H
        P[:] = I_KH @ P @ I_KH.T + K @ R @ K.T  # Joseph form: P = (I-KH) P (I-KH)ᵀ + K R Kᵀ
        kf.y, kf.S, kf.SI, kf.K = y, S, SI, K
        np.copyto(kf.x_post, x)
        np.copyto(kf.P_post, P)
        return True

    def _catch_up(self, stamp_ns: int) -> None:
        if stamp_ns < self.stamp_ns:
            self.stats.late_measurements += 1
        self.predict_to(stamp_ns)

    def update_wheel(self, stamp_ns: int, twist: BodyTwist, mode: MotionMode = MotionMode.UNKNOWN) -> Outcome:
        """Fuse a body twist from the base driver, read as the motion `mode` says (see `MotionMode`)."""
        self._catch_up(stamp_ns)
        cfg = self.config
        rel = cfg.wheel_relative_std
        z = np.array(twist, dtype=float)
        std = np.array(
            [
                cfg.wheel_linear_std + rel * abs(twist.vx),
                cfg.wheel_linear_std + rel * abs(twist.vy),
                cfg.wheel_angular_std + rel * abs(twist.wz),
            ]
        )
        zero_lin, zero_ang = cfg.wheel_known_zero_linear_std, cfg.wheel_known_zero_angular_std
        if mode in (MotionMode.PARK, MotionMode.STOPPED):
            z[:] = 0.0
            std[:] = (zero_lin, zero_lin, zero_ang)
        elif mode is MotionMode.SPIN:
            z[:2] = 0.0
            std[:2] = zero_lin
        elif mode is MotionMode.PARALLEL:
            z[2] = 0.0
            std[2] = zero_ang
        elif mode is MotionMode.ACKERMANN:
            z[1] = 0.0
            std[1] = zero_lin
            std[2] = cfg.wheel_derived_angular_std + rel * abs(twist.wz)
        R = np.diag(std**2)
        H = self._H_twist
        if self._update(z, H @ self.x, H, R, None):
            self.stats.wheel_fused += 1
            return Outcome.FUSED
        self.stats.wheel_rejected += 1
        log.debug("wheel twist %s rejected by the gate", twist)
        return Outcome.REJECTED

    def check_vo_timeout(self, now_ns: int) -> bool:
        """Mark the VO stream lost when no sample arrived for `vo_timeout_s`; True while lost."""
        if self._vo_lost or self._last_vo_stamp_ns is None:
            return self._vo_lost
        if (now_ns - self._last_vo_stamp_ns) * 1e-9 > self.config.vo_timeout_s:
            self._vo_lost = True
            self.stats.vo_losses += 1
            log.info(
                "T265 stream lost (no sample for > %s s); continuing on wheels", self.config.vo_timeout_s
            )
        return self._vo_lost

    def update_vo(self, sample: VisualOdometrySample) -> Outcome:
        """Fuse one T265 sample (pose in its own frame, base body twist); the outcome of the pose part."""
        if self._last_vo_stamp_ns is not None and sample.stamp_ns <= self._last_vo_stamp_ns:
            return Outcome.DUPLICATE
        if not _finite(sample.pose) or (sample.twist is not None and not _finite(sample.twist)):
            # dropped before anything can anchor on it: one NaN in P spreads through every update
            self.stats.vo_non_finite += 1
            return Outcome.REJECTED
        self._catch_up(sample.stamp_ns)
        self._last_vo_stamp_ns = sample.stamp_ns
        cfg = self.config
        if self._vo_lost:
            self._vo_lost = False
            self._vo_frame_suspect = True  # the T265 may have restarted its frame
            self.stats.vo_recoveries += 1
            log.info("T265 stream back")
        if sample.confidence < cfg.vo_min_confidence:
            self.stats.vo_low_confidence += 1
            if sample.confidence == 0:
                self._vo_frame_suspect = True  # tracking failed: its frame may jump when it returns
            return Outcome.LOW_CONFIDENCE
        scale = cfg.vo_medium_confidence_std_scale if sample.confidence == 2 else 1.0
        if sample.twist is not None:
            self._update_vo_twist(sample.twist, scale)
        if not self._vo_anchored:
            self._anchor(sample.pose, scale)
            return Outcome.ANCHORED
        if self._vo_frame_suspect:
            self._vo_frame_suspect = False
            # after a gap: keep the old alignment only if the sample passes the gate through it
            if cfg.vo_keep_consistent_frame and self._update_vo_pose(sample.pose, scale):
                self.stats.vo_frames_kept += 1
                self.stats.vo_pose_fused += 1
                log.info("T265 back in its old frame; alignment kept")
                return Outcome.FUSED
            log.info("T265 back in a new frame; re-anchoring it to the estimate")
            self._anchor(sample.pose, scale)
            return Outcome.ANCHORED
        if self._update_vo_pose(sample.pose, scale):
            self._vo_rejected_since_ns = None
            self.stats.vo_pose_fused += 1
            return Outcome.FUSED
        self.stats.vo_pose_rejected += 1
        if self._vo_rejected_since_ns is None:
            self._vo_rejected_since_ns = sample.stamp_ns
        elif (sample.stamp_ns - self._vo_rejected_since_ns) * 1e-9 >= cfg.vo_reanchor_after_s:
            log.info(
                "T265 poses rejected for %s s: treating it as a jump and re-anchoring",
                cfg.vo_reanchor_after_s,
            )
            self.stats.vo_jump_reanchors += 1
            self._anchor(sample.pose, scale)
        return Outcome.REJECTED

    def _vo_pose_noise(self, scale: float) -> FloatArray:
        cfg = self.config
        return np.diag(np.array([cfg.vo_xy_std, cfg.vo_xy_std, cfg.vo_yaw_std]) ** 2) * scale**2

    def _update_vo_twist(self, twist: BodyTwist, scale: float) -> None:
        cfg = self.config
        std = np.array([cfg.vo_linear_velocity_std] * 2 + [cfg.vo_angular_velocity_std]) * scale
        H = self._H_twist
        if self._update(np.array(twist, dtype=float), H @ self.x, H, np.diag(std**2), None):
            self.stats.vo_twist_fused += 1
        else:
            self.stats.vo_twist_rejected += 1

    def _update_vo_pose(self, pose_vo: Pose2D, scale: float) -> bool:
        """z = pose in vo; h(x) = T_odom_vo⁻¹ ⊕ pose_odom, with H = ∂h/∂x over pose and alignment."""
        x = self.x
        dx, dy = x[0] - x[6], x[1] - x[7]
        ca, sa = math.cos(x[8]), math.sin(x[8])
        hx = np.array([ca * dx + sa * dy, -sa * dx + ca * dy, wrap_angle(float(x[2] - x[8]))])
        H = self._H_pose
        H[0, 0], H[0, 1], H[1, 0], H[1, 1] = ca, sa, -sa, ca  # ∂h_xy/∂p = R(-a_yaw)
        H[0, 6], H[0, 7], H[1, 6], H[1, 7] = -ca, -sa, sa, -ca  # ∂h_xy/∂a_xy = -R(-a_yaw)
        H[0, 8] = -sa * dx + ca * dy  # ∂h_xy/∂a_yaw = R'(-a_yaw)(p - a)
        H[1, 8] = -ca * dx - sa * dy
        H[2, 2], H[2, 8] = 1.0, -1.0
        return self._update(np.array(pose_vo, dtype=float), hx, H, self._vo_pose_noise(scale), 2)

    def _anchor(self, pose_vo: Pose2D, scale: float) -> None:
        """Align the VO frame so that `pose_vo` maps onto the current estimate: a = p ⊕ z⁻¹.

        The alignment's covariance follows from the pose's (fully correlated with it) and the
        measurement's: P_aa = Gp P_pp Gpᵀ + Gz R Gzᵀ, P_a· = Gp P_p·, as when a landmark is initialised.
        """
        x, P = self.x, self.P
        yaw = float(x[2])
        w = pose_vo.inverse()  # w = z⁻¹
        c, s = math.cos(yaw), math.sin(yaw)
        x[6] = x[0] + c * w.x - s * w.y
        x[7] = x[1] + s * w.x + c * w.y
        x[8] = wrap_angle(yaw + w.yaw)
        Gp = np.array([[1.0, 0.0, -s * w.x - c * w.y], [0.0, 1.0, c * w.x - s * w.y], [0.0, 0.0, 1.0]])
        cz, sz = math.cos(pose_vo.yaw), math.sin(pose_vo.yaw)
        zx, zy = pose_vo.x, pose_vo.y
        dw_dz = np.array([[-cz, -sz, sz * zx - cz * zy], [sz, -cz, cz * zx + sz * zy], [0.0, 0.0, -1.0]])
        da_dw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Gz = da_dw @ dw_dz
        P_p_all = P[POSE, :].copy()
        P[ANCHOR, :] = Gp @ P_p_all  # P_a· = Gp P_p·
        P[:, ANCHOR] = P[ANCHOR, :].T
        P[ANCHOR, ANCHOR] = Gp @ P[POSE, POSE] @ Gp.T + Gz @ self._vo_pose_noise(scale) @ Gz.T
        self._vo_anchored = True
        self._vo_rejected_since_ns = None
        self.stats.vo_anchors += 1


__all__ = ["FusionConfig", "FusionStats", "OdometryFilter", "Outcome", "PoseEstimate"]
