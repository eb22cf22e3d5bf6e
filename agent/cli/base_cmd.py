"""`owmm base status|drive`: Ranger Mini 2 diagnostics over CAN (one screen of state; a short drive)."""

from __future__ import annotations

import argparse
import contextlib
from typing import Any

from agent.base import ranger_codec as rc
from agent.base.interface import BaseLimits
from agent.base.ranger_driver import RangerBase, RangerConfig, RangerState, Stamped
from agent.clock import WallClock
from agent.errors import DeviceTimeoutError
from agent.ranges import Range, flag, range_of, symmetric
from agent.types import BodyTwist

_STOP_TIMEOUT_S = 5.0  # for the base to report standstill after the drive (it decelerates on its own)
_DRIVE_SECONDS = Range(0.0, 10.0, "s", "a short diagnostic drive", low_open=True)
_LISTEN_SECONDS = Range(0.0, 60.0, "s", "a wait for the bus")


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("base", help="Ranger Mini 2 base diagnostics over CAN")
    actions = parser.add_subparsers(dest="base_action", metavar="ACTION", required=True)
    status = actions.add_parser("status", help="listen (sending nothing) and print the decoded state")
    status.add_argument(
        "--listen", type=flag(_LISTEN_SECONDS), default=0.5, help="seconds to listen before printing"
    )
    status.add_argument(
        "--wait",
        type=flag(_LISTEN_SECONDS),
        default=3.0,
        help="seconds to wait beyond --listen for the first 0x211 and 0x291 (a slow or loaded bus)",
    )
    drive = actions.add_parser("drive", help="take control and hold a body twist for some seconds")
    # The same ceilings as the config's BaseLimits (docs/config-ranges.md): argparse refuses a flag
    # outside them with exit 2, before anything is sent.
    linear = range_of(BaseLimits, "max_linear_speed")
    angular = range_of(BaseLimits, "max_angular_speed")
    drive.add_argument("--vx", type=flag(symmetric(linear)), default=0.0, help="m/s forward")
    drive.add_argument("--vy", type=flag(symmetric(linear)), default=0.0, help="m/s left")
    drive.add_argument("--wz", type=flag(symmetric(angular)), default=0.0, help="rad/s counter-clockwise")
    drive.add_argument("--seconds", type=flag(_DRIVE_SECONDS), required=True)
    drive.add_argument("--max-speed", type=flag(linear), default=0.3, help="m/s limit for this drive")
    for p in (status, drive):
        p.add_argument("--interface", default="socketcan")
        p.add_argument("--channel", default="can0")
    status.set_defaults(func=run_status)
    drive.set_defaults(func=run_drive)


def run_status(args: argparse.Namespace) -> int:
    config = RangerConfig(interface=args.interface, channel=args.channel, take_control=False)
    with RangerBase(config) as base:
        base.clock.sleep(args.listen)
        with contextlib.suppress(DeviceTimeoutError):  # the screen then says which frames never came
            base.wait_for(
                lambda s: s.system is not None and s.motion_mode is not None,
                args.wait,
                "0x211 and 0x291",
            )
        print(format_state(base.state(), base.clock.now_ns()))
    return 0


def run_drive(args: argparse.Namespace) -> int:
    limits = BaseLimits(max_linear_speed=args.max_speed)
    config = RangerConfig(interface=args.interface, channel=args.channel, limits=limits)
    clock = WallClock()
    with RangerBase(config, clock=clock) as base:
        start = base.wheel_odometry().pose
        end_ns = clock.now_ns() + round(args.seconds * 1e9)
        sent = BodyTwist()
        while clock.now_ns() < end_ns:
            sent = base.set_twist(BodyTwist(args.vx, args.vy, args.wz))
            clock.sleep(0.05)
        base.set_twist(BodyTwist())
        still = base.wait_for(
            lambda s: s.motion is not None and s.motion.value[:3] == (0.0, 0.0, 0.0),
            _STOP_TIMEOUT_S,
            "0x221 to report standstill",
        ).motion
        assert still is not None
        base.wait_for(
            lambda s: s.odometers is not None and s.odometers.stamp_ns > still.stamp_ns,
            _STOP_TIMEOUT_S,
            "0x311 after standstill",
        )
        pose = base.wheel_odometry().pose.relative_to(start)
        print(f"last sent twist: vx {sent.vx:+.3f} m/s  vy {sent.vy:+.3f} m/s  wz {sent.wz:+.3f} rad/s")
        print(f"odometry moved:  x {pose.x:+.3f} m  y {pose.y:+.3f} m  yaw {pose.yaw:+.3f} rad")
        print(f"odometers:       {base.odometer().distance:+.3f} m (mean of left and right)")
        st = base.state().stats
        print(
            f"odometer check:  {st.odometer_windows} windows, {st.odometer_disagreements} disagreed "
            f"(odometer_check = {config.odometer_check})"
        )
    return 0


def _age(item: Stamped[Any] | None, now_ns: int) -> str:
    return "never" if item is None else f"{(now_ns - item.stamp_ns) * 1e-6:.0f} ms ago"


def format_state(state: RangerState, now_ns: int) -> str:
    """One screen of decoded state, each line with the age of its frame."""
    lines = [f"link: {state.link.value}" + (f" ({state.link_error})" if state.link_error else "")]
    if state.system is not None:
        s = state.system.value
        errors = ", ".join(rc.describe_errors(s.error_code)) or "none"
        lines.append(
            f"system [{_age(state.system, now_ns)}]: {s.vehicle_state.name}, control {s.control_mode.name}, "
            f"battery {s.battery_voltage:.1f} V, errors: {errors}"
        )
    else:
        lines.append("system: no 0x211 received")
    if state.motion_mode is not None:
        m = state.motion_mode.value
        lines.append(
            f"mode [{_age(state.motion_mode, now_ns)}]: {m.mode.name}{' (changing)' if m.changing else ''}"
        )
    if state.motion is not None:
        v = state.motion.value
        lines.append(
            f"motion [{_age(state.motion, now_ns)}]: linear {v.linear:+.3f} m/s, "
            f"angular {v.angular:+.3f} rad/s, lateral {v.lateral:+.3f} m/s, steering {v.steering:+.3f} rad"
        )
    if state.steering is not None:
        lines.append("steering angles (5-8): " + " ".join(f"{a:+.3f}" for a in state.steering.value.angles))
    if state.wheels is not None:
        lines.append("wheel speeds (1-4):    " + " ".join(f"{a:+.3f}" for a in state.wheels.value.speeds))
    if state.odometers is not None:
        o = state.odometers.value
        lines.append(f"odometers: left {o.left:+.3f} m, right {o.right:+.3f} m")
    if state.radio is not None:
        r = state.radio.value
        lines.append(f"RC: SWA {r.swa.name} SWB {r.swb.name} SWC {r.swc.name} SWD {r.swd.name}")
    if state.bms is not None:
        b = state.bms.value
        lines.append(
            f"BMS: SOC {b.soc_percent} %, SOH {b.soh_percent} %, {b.voltage:.2f} V, {b.current:+.1f} A, "
            f"{b.temperature_c:.1f} °C"
        )
    for actuator in state.actuators:
        if actuator is not None:
            a = actuator.value
            lines.append(
                f"actuator {a.actuator}: {a.motor_speed_rpm:+d} rpm, {a.current:.1f} A, "
                f"{a.position_pulses} pulses"
            )
    st = state.stats
    lines.append(
        f"frames: {st.frames_received} received, {st.frames_decoded} decoded, {st.unknown_ids} unknown IDs, "
        f"{st.codec_errors} malformed"
    )
    return "\n".join(lines)
