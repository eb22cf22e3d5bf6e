"""`python -m firmware_shims.xarm` / `owmm-xarm-mock`: run the mock controller until SIGTERM or Ctrl-C."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading

from firmware_shims.xarm.controller import DEFAULT_VERSION, Controller
from firmware_shims.xarm.currents import CurrentModel, DefaultCurrentModel, TorqueCurrentModel
from firmware_shims.xarm.server import DEFAULT_CONTROL_PORT, MockServer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="owmm-xarm-mock", description=__doc__)
    parser.add_argument("--ip", default="127.0.0.1", help="loopback address to bind (127.0.0.0/8)")
    parser.add_argument("--control-port", type=int, default=DEFAULT_CONTROL_PORT)
    parser.add_argument("--version", default=DEFAULT_VERSION, help="reg 1 reply (firmware gates, spec §1.5)")
    parser.add_argument(
        "--current-model",
        choices=["default", "torque"],
        default="default",
        help="default: gravity + friction + injectable spikes; torque: I = tau / kt (control op set_torques)",
    )
    parser.add_argument(
        "--torque-constant", type=float, default=0.1, help="kt in N·m/A for --current-model torque"
    )
    parser.add_argument("--log-level", default="WARNING")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    try:
        model: CurrentModel = (
            TorqueCurrentModel([args.torque_constant] * 6)
            if args.current_model == "torque"
            else DefaultCurrentModel()
        )
        controller = Controller(version=args.version, current_model=model)
        server = MockServer(args.ip, control_port=args.control_port, controller=controller)
        server.start()
    except (OSError, ValueError) as err:
        print(json.dumps({"ready": False, "error": str(err)}), flush=True)
        return 1
    # One line on stdout tells a parent process that every port is listening.
    print(json.dumps({"ready": True, "ip": args.ip, "control_port": args.control_port}), flush=True)
    try:
        done.wait()
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
