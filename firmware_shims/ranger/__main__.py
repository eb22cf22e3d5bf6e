"""`python -m firmware_shims.ranger` / `owmm-ranger-emulator`: run the Ranger Mini 2 emulator on a CAN bus."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

import can

from firmware_shims.ranger.control import serve_lines, serve_tcp
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="owmm-ranger-emulator", description=__doc__)
    p.add_argument("--interface", default="socketcan", help="python-can interface (socketcan, virtual, ...)")
    p.add_argument("--channel", default="vcan0")
    p.add_argument(
        "--control",
        choices=["none", "stdin"],
        default="none",
        help="stdin: JSON-lines control on stdin/stdout (see control.py); a ready line is printed first",
    )
    p.add_argument("--control-port", type=int, default=None, help="also serve control on 127.0.0.1:PORT")
    p.add_argument("--tick-ms", type=float, default=2.0)
    p.add_argument("--main-rate-hz", type=float, default=50.0)
    p.add_argument("--actuator-rate-hz", type=float, default=50.0, help="0x251-0x258")
    p.add_argument("--driver-rate-hz", type=float, default=10.0, help="0x261-0x268")
    p.add_argument("--bms-rate-hz", type=float, default=5.0)
    p.add_argument("--watchdog-ms", type=float, default=500.0)
    p.add_argument("--watchdog-sets-error", action="store_true", help="raise 0x0200 on a command timeout")
    p.add_argument("--mode-change-ms", type=float, default=300.0)
    p.add_argument("--seed", type=int, default=0)
    for name in ("estop", "rc-override", "low-battery", "silent"):
        p.add_argument(f"--{name}", action="store_true", help=f"start with the {name} fault on")
    p.add_argument("--motor-fault", type=int, default=0, help="latch a fault on motor 1..4 at start")
    p.add_argument("--drop-probability", type=float, default=0.0)
    p.add_argument("--corrupt-probability", type=float, default=0.0)
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    config = EmulatorConfig(
        tick=args.tick_ms / 1000.0,
        main_rate_hz=args.main_rate_hz,
        actuator_rate_hz=args.actuator_rate_hz,
        driver_rate_hz=args.driver_rate_hz,
        bms_rate_hz=args.bms_rate_hz,
        watchdog=args.watchdog_ms / 1000.0,
        watchdog_sets_error=args.watchdog_sets_error,
        mode_change_time=args.mode_change_ms / 1000.0,
        seed=args.seed,
    )
    emulator = RangerEmulator(lambda: can.Bus(interface=args.interface, channel=args.channel), config=config)
    for name in ("estop", "rc_override", "low_battery", "silent"):
        if getattr(args, name):
            emulator.set_fault(name, True)
    emulator.set_fault("motor_fault", args.motor_fault)
    emulator.set_fault("drop_probability", args.drop_probability)
    emulator.set_fault("corrupt_probability", args.corrupt_probability)

    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        emulator.start()
    except (can.CanError, OSError) as err:
        print(f"cannot open {args.interface}:{args.channel}: {err}", file=sys.stderr)
        return 1
    ready: dict[str, object] = {"ready": True, "interface": args.interface, "channel": args.channel}
    if args.control_port is not None:
        _, ready["control_port"] = serve_tcp(emulator, args.control_port, done.set)
    if args.control == "stdin":
        print(json.dumps(ready), flush=True)
        threading.Thread(
            target=serve_lines,
            args=(emulator, sys.stdin, sys.stdout, done.set),
            daemon=True,
            name="emu-stdin",
        ).start()
    else:
        print(json.dumps(ready), file=sys.stderr, flush=True)
    try:
        while not done.wait(0.2):
            pass
    finally:
        emulator.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
