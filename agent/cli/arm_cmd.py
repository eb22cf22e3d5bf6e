"""`owmm arm status|record-currents`: check an xArm (or the mock) and record current logs for calibration."""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path
from typing import Any

from agent.arm.interface import ArmLimits
from agent.arm.thresholds import DEFAULT_PATH, load_thresholds
from agent.arm.xarm import XArm, XArmConfig
from agent.ranges import Range, flag, range_of
from agent.safety import SafetyMonitor
from agent.types import Twist3D

# The sweep meets ArmLimits' ceiling (the xArm's TCP limit); the default limits then clamp it further.
_SWEEP_SPEED = Range(0.0, range_of(ArmLimits, "max_linear_speed").high, "m/s", "the xArm's TCP speed limit")
_RECORD_SECONDS = Range(0.0, 3600.0, "s", "a recording of nominal currents", low_open=True)


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("arm", help="xArm 6: status, current recording")
    parser.add_argument("action", choices=["status", "record-currents"])
    parser.add_argument("--ip", default=XArmConfig().ip, help="controller address (the mock: 127.0.0.1)")
    parser.add_argument("--thresholds", type=Path, default=DEFAULT_PATH)
    parser.add_argument(
        "--seconds", type=flag(_RECORD_SECONDS), default=5.0, help="record-currents: how long"
    )
    parser.add_argument("--out", type=Path, default=Path("currents.csv"), help="record-currents: CSV log")
    parser.add_argument(
        "--sweep-speed",
        type=flag(_SWEEP_SPEED),
        default=0.0,
        help="record-currents: nominal x sweep speed, m/s (0: hold still)",
    )
    parser.add_argument("--no-gripper", action="store_true")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = XArmConfig(ip=args.ip, gripper=not args.no_gripper)
    if args.action == "record-currents":
        # Recording nominal currents must not be cut short by the thresholds it is meant to replace.
        with XArm(config, safety=SafetyMonitor([1e6] * 6)) as arm:
            return _record(arm, args)
    thresholds = load_thresholds(args.thresholds)
    safety = SafetyMonitor(thresholds.thresholds_a)
    with XArm(config, safety=safety) as arm:
        pose = arm.ee_pose()
        sample = arm.joint_currents(max_age_s=0.5)
        print(f"xArm {args.ip}: link up, reports {'ok' if arm.reports_ok else 'LOST'}")
        print(f"  TCP  x={pose.x:.4f} y={pose.y:.4f} z={pose.z:.4f} m")
        print(f"  joints {', '.join(f'{a:+.3f}' for a in arm.joint_angles())} rad")
        print(f"  currents {', '.join(f'{a:+.2f}' for a in sample.amps)} A")
        print(
            f"  thresholds {', '.join(f'{a:.2f}' for a in thresholds.thresholds_a)} A ({thresholds.source})"
        )
        print(f"  fault: {arm.fault or 'none'}; safety: {safety.event or 'clear'}")
        return 0


def _record(arm: XArm, args: argparse.Namespace) -> int:
    start = time.monotonic()
    last_ns = 0
    rows = 0
    with args.out.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["stamp_ns", *(f"j{i}" for i in range(1, 7))])
        while (elapsed := time.monotonic() - start) < args.seconds:
            if args.sweep_speed > 0.0:  # a slow back-and-forth sweep along x: nominal motion
                vx = args.sweep_speed * math.copysign(1.0, math.sin(2 * math.pi * elapsed / 2.0))
                arm.set_ee_twist(Twist3D(vx, 0.0, 0.0), duration_s=0.1)
            sample = arm.joint_currents(max_age_s=0.5)
            if sample.stamp_ns != last_ns:
                last_ns = sample.stamp_ns
                writer.writerow([sample.stamp_ns, *(f"{a:.4f}" for a in sample.amps)])
                rows += 1
            time.sleep(0.01)
    arm.stop()
    print(f"wrote {rows} samples to {args.out}")
    return 0
