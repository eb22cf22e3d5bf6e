"""Return-to-start error over 100 seeded simulated resets (wheel-only, VO-only, fused) and the EKF rate."""

from __future__ import annotations

import math
import time
from dataclasses import fields
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from agent.base.ranger_kinematics import integrate_twist
from agent.odometry.ekf import FusionConfig, OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.interface import VisualOdometrySample
from agent.odometry.modes import MotionMode
from agent.odometry.return_to_start import ResetConfig, ResetError, ReturnToStart, TrialStartBounds
from agent.types import BodyTwist, Pose2D
from harness.odometry_sim import (
    KinematicBase,
    ResetTrialSpec,
    SteppedClock,
    VisualOdometryErrorParams,
    WheelErrorParams,
    run_reset_trial,
)

SEEDS = range(100)


def _describe(obj: Any) -> str:
    return ", ".join(f"{f.name}={getattr(obj, f.name)!r}" for f in fields(obj))


def reset_errors() -> None:
    print("error models (defaults, not tuned per configuration):")
    print(f"  wheel: {_describe(WheelErrorParams())}")
    print(f"  T265:  {_describe(VisualOdometryErrorParams())}")
    print(f"  episode: {_describe(ResetTrialSpec())}")
    cfg = ResetConfig()
    print(f"  trial gate: {_describe(TrialStartBounds())}")
    print(
        f"  reset tolerance: {cfg.position_tolerance * 100:.1f} cm, {math.degrees(cfg.yaw_tolerance):.2f} deg"
    )
    print(f"\nreturn-to-start true error over {len(SEEDS)} seeded resets (kinematic base, sim time),")
    print("all resets counted whether or not the trial gate admitted them:")
    head = "  sources  pos median   pos p95   yaw median   yaw p95  unreached refused  jumps drops wall s"
    print(head)
    admitted_rows = []
    for sources in ("wheel", "vo", "fused"):
        start = time.perf_counter()
        outcomes = [run_reset_trial(seed, sources) for seed in SEEDS]
        elapsed = time.perf_counter() - start
        pos = np.array([o.position_error for o in outcomes]) * 100.0
        yaw = np.degrees([o.yaw_error for o in outcomes])
        refused = [o.failure is not None and o.failure.startswith("TrialStartRefused") for o in outcomes]
        unreached = sum(o.failure is not None for o in outcomes) - sum(refused)
        jumps, drops = sum(o.vo_jumps for o in outcomes), sum(o.vo_dropouts for o in outcomes)
        print(
            f"  {sources:<7} {np.median(pos):7.2f} cm {np.percentile(pos, 95):7.2f} cm"
            f" {np.median(yaw):8.3f} deg {np.percentile(yaw, 95):7.3f} deg"
            f" {unreached:7d} {sum(refused):7d} {jumps:6d} {drops:5d} {elapsed:6.1f}"
        )
        admitted = [o for o in outcomes if o.failure is None]
        if admitted:
            a_pos = np.array([o.position_error for o in admitted]) * 100.0
            a_yaw = np.degrees([o.yaw_error for o in admitted])
            admitted_rows.append((sources, len(admitted), a_pos, a_yaw))
    print("the resets the gate admitted (the trials that would start):")
    for sources, n, a_pos, a_yaw in admitted_rows:
        print(
            f"  {sources:<7} n={n:3d}  pos median {np.median(a_pos):.2f} cm, max {a_pos.max():.2f} cm;"
            f" yaw median {np.median(a_yaw):.3f} deg, max {a_yaw.max():.3f} deg"
        )


def update_rate() -> None:
    rng = np.random.default_rng(0)
    n = 20_000
    dt_ns = 20_000_000
    truth = BodyTwist(0.2, 0.0, 0.1)
    wheel = [BodyTwist(*(np.array(truth) + rng.normal(0, 0.01, 3))) for _ in range(n)]
    vo = []
    pose = Pose2D(0.0, 0.0, 0.0)  # the base on its 2 m circle; VO sees it half a period later
    for k in range(n):
        pose = integrate_twist(pose, truth, dt_ns * 1e-9)
        noisy = Pose2D(*(np.array(pose) + rng.normal(0, 0.002, 3)))
        vo.append(VisualOdometrySample((k + 1) * dt_ns + dt_ns // 2, noisy, truth, 3))
    ekf = OdometryFilter(FusionConfig(gate_probability=0.999999))
    # Wheel and VO calls interleaved in time order, so each call predicts to its own stamp first.
    # Process time as well as wall time: the machine is shared, and wall time counts the others' load.
    wheel_s = wheel_cpu = vo_s = vo_cpu = 0.0
    for k in range(n):
        wall, cpu = time.perf_counter(), time.process_time()
        ekf.update_wheel((k + 1) * dt_ns, wheel[k], MotionMode.UNKNOWN)
        mid_wall, mid_cpu = time.perf_counter(), time.process_time()
        ekf.update_vo(vo[k])
        end_wall, end_cpu = time.perf_counter(), time.process_time()
        wheel_s += mid_wall - wall
        wheel_cpu += mid_cpu - cpu
        vo_s += end_wall - mid_wall
        vo_cpu += end_cpu - mid_cpu
    st = ekf.stats
    rejected = st.wheel_rejected + st.vo_twist_rejected + st.vo_pose_rejected
    print("\nfilter rate on this CPU (9-state EKF; each call = predict + gated update(s)), wall | CPU time:")
    print(
        f"  ({st.predictions} predictions; fused: {st.wheel_fused} wheel, {st.vo_twist_fused} VO twist,"
        f" {st.vo_pose_fused} VO pose; rejected: {rejected};"
        f" late: {st.late_measurements})"
    )
    print(
        f"  wheel twist calls:      {n / wheel_s:7.0f} /s | {n / wheel_cpu:7.0f} /s"
        f"  ({wheel_cpu / n * 1e6:.1f} us)"
    )
    print(f"  T265 pose+twist calls:  {n / vo_s:7.0f} /s | {n / vo_cpu:7.0f} /s  ({vo_cpu / n * 1e6:.1f} us)")
    updates = n + 2 * n  # one gated update per wheel call, two (twist, pose) per VO call
    print(
        f"  gated EKF updates:      {updates / (wheel_s + vo_s):7.0f} /s"
        f" | {updates / (wheel_cpu + vo_cpu):7.0f} /s"
    )
    print(
        f"  measurement calls:      {2 * n / (wheel_s + vo_s):7.0f} /s"
        f" | {2 * n / (wheel_cpu + vo_cpu):7.0f} /s"
    )

    # filterpy's generic update on the same arrays, for comparison
    fp = ExtendedKalmanFilter(dim_x=9, dim_z=3)
    fp.x, fp.P = ekf.x.copy(), ekf.P.copy()
    H = np.zeros((3, 9))
    H[:, 3:6] = np.eye(3)
    R = np.eye(3) * 1e-4
    z = np.array([0.2, 0.0, 0.1])
    m = 5_000
    cpu = time.process_time()
    for _ in range(m):
        fp.update(z, lambda _x: H, lambda x: H @ x, R=R)
        fp.predict()
    fp_cpu = time.process_time() - cpu
    print(f"  filterpy EKF.update + predict, fixed F and Q, no gate (comparison): {m / fp_cpu:7.0f} /s CPU")


def reset_under_feedback_lag() -> None:
    """Resets on wheels alone when every wheel frame is read late (a loaded machine's receive backlog)."""
    lags_s = (0.0, 0.25, 0.5, 1.0, 2.0, 3.0)
    goals = [
        Pose2D(*np.random.default_rng(seed).uniform((-0.2, -0.2, -0.3), (0.2, 0.2, 0.3)))
        for seed in range(10)
    ]
    cfg = ResetConfig()
    print(f"\nreturn to start behind a feedback lag, wheels only, {len(goals)} seeded goals (0.2 m, 0.3 rad)")
    print("(kinematic base, sim time; truth error of the resets that ended reached):")
    print("  lag s  reached  rounds median  duration median s  max pos error cm  max yaw error deg")
    for lag_s in lags_s:
        reached, rounds, durations, pos, yaw = 0, [], [], [], []
        for goal in goals:
            clock = SteppedClock(0.01)
            base = KinematicBase(clock, feedback_lag_s=lag_s).open()
            clock.sleep(lag_s + 0.1)
            odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
            try:
                result = ReturnToStart(base, odometry, clock, cfg).drive_to(goal)
            except ResetError:
                continue
            finally:
                base.close()
            error = base.true_pose().relative_to(goal)
            reached += 1
            rounds.append(result.rounds)
            durations.append(result.duration_s)
            pos.append(math.hypot(error.x, error.y) * 100.0)
            yaw.append(math.degrees(abs(error.yaw)))
        if reached:
            print(
                f"  {lag_s:5.2f} {reached:5d}/{len(goals)} {np.median(rounds):10.0f}"
                f" {np.median(durations):16.1f} {max(pos):17.2f} {max(yaw):18.3f}"
            )
        else:
            print(f"  {lag_s:5.2f}     0/{len(goals)}")


def main() -> None:
    reset_errors()
    reset_under_feedback_lag()
    update_rate()


if __name__ == "__main__":
    main()
