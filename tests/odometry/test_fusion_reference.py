"""The fusion EKF against a plain-numpy reference of the same model; Jacobians against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from agent.odometry.ekf import FusionConfig, OdometryFilter, Outcome, chi2_quantile
from agent.odometry.interface import VisualOdometrySample
from agent.odometry.modes import MotionMode
from agent.types import BodyTwist, Pose2D

pytestmark = pytest.mark.unit


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def f(x: np.ndarray, dt: float) -> np.ndarray:
    """Omni process model: pose integrates the body twist rotated into odom."""
    px, py, yaw, vx, vy, wz = x[:6]
    out = x.copy()
    out[0] = px + (math.cos(yaw) * vx - math.sin(yaw) * vy) * dt
    out[1] = py + (math.sin(yaw) * vx + math.cos(yaw) * vy) * dt
    out[2] = wrap(yaw + wz * dt)
    return out


def h_vo(x: np.ndarray) -> np.ndarray:
    """VO pose: the base pose seen from the VO frame whose origin in odom is x[6:9]."""
    dx, dy = x[0] - x[6], x[1] - x[7]
    a = x[8]
    return np.array(
        [math.cos(a) * dx + math.sin(a) * dy, -math.sin(a) * dx + math.cos(a) * dy, wrap(x[2] - a)]
    )


def numeric_jacobian(fun, x: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps))
    return np.array(cols).T


class ReferenceEKF:
    """The same filter written the plain way: full matrices, textbook update, no gating."""

    def __init__(self, cfg: FusionConfig, x0: np.ndarray, P0: np.ndarray) -> None:
        self.cfg, self.x, self.P = cfg, x0.copy(), P0.copy()

    def predict(self, dt: float) -> None:
        c = self.cfg
        F = numeric_jacobian(lambda x: f(x, dt), self.x)
        yaw = self.x[2]
        R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        G = np.zeros((9, 3))
        G[0:2, 0:2] = R * dt**2 / 2
        G[2, 2] = dt**2 / 2
        G[3:6, 0:3] = np.eye(3) * dt
        Q = G @ np.diag([c.accel_std_linear**2] * 2 + [c.accel_std_angular**2]) @ G.T
        speed, rate = math.hypot(self.x[3], self.x[4]), abs(self.x[5])
        vo_xy = c.vo_slow_drift_xy_per_sqrt_m if speed < c.vo_slow_speed else c.vo_drift_xy_per_sqrt_m
        Q += np.diag(
            [c.wheel_drift_xy_per_sqrt_m**2 * speed * dt] * 2
            + [c.wheel_drift_yaw_per_sqrt_rad**2 * rate * dt, 0, 0, 0]
            + [vo_xy**2 * speed * dt] * 2
            + [c.vo_drift_yaw_per_sqrt_rad**2 * rate * dt]
        )
        self.x = f(self.x, dt)
        self.P = F @ self.P @ F.T + Q

    def update(
        self, z: np.ndarray, hx: np.ndarray, H: np.ndarray, R: np.ndarray, yaw_row: int | None
    ) -> None:
        y = z - hx
        if yaw_row is not None:
            y[yaw_row] = wrap(y[yaw_row])
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.x[2], self.x[8] = wrap(self.x[2]), wrap(self.x[8])
        self.P = (np.eye(9) - K @ H) @ self.P  # the short form: equal to Joseph's for the optimal gain

    def update_twist(self, z: np.ndarray, R: np.ndarray) -> None:
        H = np.hstack([np.zeros((3, 3)), np.eye(3), np.zeros((3, 3))])
        self.update(z, H @ self.x, H, R, None)

    def update_vo_pose(self, z: np.ndarray, R: np.ndarray) -> None:
        self.update(z, h_vo(self.x), numeric_jacobian(h_vo, self.x), R, 2)


def seeded_run(seed: int, steps: int = 200):
    """A curved trajectory with noisy wheel and VO samples, interleaved at 50 Hz each."""
    rng = np.random.default_rng(seed)
    pose, dt = Pose2D(0.0, 0.0, 0.0), 0.02
    for k in range(steps):
        twist = BodyTwist(0.2 + 0.1 * math.sin(k / 30), 0.05 * math.cos(k / 20), 0.3 * math.sin(k / 40))
        pose = pose.compose(Pose2D(twist.vx * dt, twist.vy * dt, twist.wz * dt))
        stamp = (k + 1) * 20_000_000
        wheel = BodyTwist(*(np.array(twist) + rng.normal(0, 0.01, 3)))
        vo_pose = Pose2D(
            pose.x + rng.normal(0, 0.003), pose.y + rng.normal(0, 0.003), pose.yaw + rng.normal(0, 0.002)
        )
        vo_twist = BodyTwist(*(np.array(twist) + rng.normal(0, 0.02, 3)))
        yield stamp, wheel, VisualOdometrySample(stamp + 10_000_000, vo_pose, vo_twist, 3)


def test_filter_matches_numpy_reference_on_seeded_data() -> None:
    cfg = FusionConfig(gate_probability=0.999999)
    ekf = OdometryFilter(cfg)
    ref: ReferenceEKF | None = None
    for stamp, wheel, vo in seeded_run(seed=7):
        if ref is None:  # the reference starts from the filter's state once the VO frame is anchored
            ekf.update_wheel(stamp, wheel, MotionMode.UNKNOWN)
            assert ekf.update_vo(vo) is Outcome.ANCHORED
            ref = ReferenceEKF(cfg, ekf.x, ekf.P)
            continue
        ref.predict((stamp - ekf.stamp_ns) * 1e-9)
        R_wheel = (
            np.diag(
                [
                    *(cfg.wheel_linear_std + cfg.wheel_relative_std * np.abs(np.array(wheel)[:2])),
                    cfg.wheel_angular_std + cfg.wheel_relative_std * abs(wheel.wz),
                ]
            )
            ** 2
        )
        ref.update_twist(np.array(wheel), R_wheel)
        assert ekf.update_wheel(stamp, wheel, MotionMode.UNKNOWN) is Outcome.FUSED
        ref.predict((vo.stamp_ns - stamp) * 1e-9)
        assert vo.twist is not None
        ref.update_twist(
            np.array(vo.twist), np.diag([cfg.vo_linear_velocity_std] * 2 + [cfg.vo_angular_velocity_std]) ** 2
        )
        ref.update_vo_pose(np.array(vo.pose), np.diag([cfg.vo_xy_std] * 2 + [cfg.vo_yaw_std]) ** 2)
        assert ekf.update_vo(vo) is Outcome.FUSED
        np.testing.assert_allclose(ekf.x, ref.x, rtol=0, atol=1e-7)
        np.testing.assert_allclose(ekf.P, ref.P, rtol=0, atol=1e-9)


def test_vo_pose_update_matches_filterpy_ekf_update() -> None:
    """One VO pose update equals filterpy's own `ExtendedKalmanFilter.update` with the same model."""
    cfg = FusionConfig()
    ekf = OdometryFilter(cfg, pose=Pose2D(0.3, -0.2, 0.4))
    ekf.update_vo(VisualOdometrySample(1_000_000, Pose2D(1.0, 2.0, -0.5), None, 3))  # anchors
    ekf.predict_to(50_000_000)
    fp = ExtendedKalmanFilter(dim_x=9, dim_z=3)
    fp.x, fp.P = ekf.x.copy(), ekf.P.copy()
    z = np.array(h_vo(ekf.x)) + np.array([0.004, -0.003, 0.002])
    fp.update(
        z,
        lambda x: numeric_jacobian(h_vo, x),
        h_vo,
        R=np.diag([cfg.vo_xy_std] * 2 + [cfg.vo_yaw_std]) ** 2,
    )
    assert ekf.update_vo(VisualOdometrySample(50_000_000, Pose2D(*z), None, 3)) is Outcome.FUSED
    np.testing.assert_allclose(ekf.x, fp.x, atol=1e-8)
    np.testing.assert_allclose(ekf.P, fp.P, atol=1e-10)


def test_process_jacobian_matches_finite_differences() -> None:
    ekf = OdometryFilter(FusionConfig(), pose=Pose2D(0.5, 0.1, 2.0))
    ekf.x[3:6] = (0.3, -0.2, 0.7)
    x0 = ekf.x.copy()
    ekf.predict(0.05)
    np.testing.assert_allclose(ekf.kf.F, numeric_jacobian(lambda x: f(x, 0.05), x0), atol=1e-7)
    np.testing.assert_allclose(ekf.x, f(x0, 0.05), atol=1e-12)


def test_anchor_propagates_pose_and_measurement_covariance() -> None:
    """a = p ⊕ z⁻¹: P_aa = Gp P_pp Gpᵀ + Gz R Gzᵀ and P_ap = Gp P_pp, with Jacobians by finite differences."""
    cfg = FusionConfig()
    ekf = OdometryFilter(cfg, pose=Pose2D(0.4, -0.3, 0.9))
    ekf.P[:3, :3] = np.diag([4e-4, 9e-4, 1e-4])
    z = np.array([1.2, -0.7, 2.5])
    x_before, P_before = ekf.x.copy(), ekf.P.copy()
    assert ekf.update_vo(VisualOdometrySample(1, Pose2D(*z), None, 3)) is Outcome.ANCHORED

    def anchor(p: np.ndarray, zz: np.ndarray) -> np.ndarray:
        return np.array(Pose2D(*p).compose(Pose2D(*zz).inverse()))

    Gp = numeric_jacobian(lambda p: anchor(p, z), x_before[:3])
    Gz = numeric_jacobian(lambda zz: anchor(x_before[:3], zz), z)
    R = np.diag([cfg.vo_xy_std] * 2 + [cfg.vo_yaw_std]) ** 2
    np.testing.assert_allclose(ekf.x[6:9], anchor(x_before[:3], z), atol=1e-12)
    np.testing.assert_allclose(ekf.P[6:9, 6:9], Gp @ P_before[:3, :3] @ Gp.T + Gz @ R @ Gz.T, atol=1e-10)
    np.testing.assert_allclose(ekf.P[6:9, :3], Gp @ P_before[:3, :3], atol=1e-10)
    assert np.allclose(ekf.P, ekf.P.T)


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 0.9999, 1 - 1e-9])
@pytest.mark.parametrize("df", [1, 3, 6])
def test_the_gate_quantile_is_scipy_stats_chi2_ppf_bit_for_bit(p: float, df: int) -> None:
    assert chi2_quantile(p, df=df) == float(chi2.ppf(p, df=df))
