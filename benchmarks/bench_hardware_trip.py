"""The hardware robot on both shims: how fast it stops arm and base after a current spike.

`make bench` (or `python -m benchmarks.bench_hardware_trip [--trials N]`) runs the Ranger emulator on
python-can's in-process `virtual` bus (no vcan0) and the xArm mock in-process on a loopback address
(port 502: run as root), opens the hardware robot on them (the same `open_hardware_robot` and drivers
as the e2e tier, from tests/e2e/hardware_shims.toml), and per trial drives both, injects a spike and
prints: spike -> trip latched, spike -> first zero arm command at the mock, spike -> first all-zero
0x111 on the bus, spike -> base standstill (emulator truth). Host timings; inside a guest kernel
everything is several times slower.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import threading
import time
from pathlib import Path

import can

from agent.base.ranger_driver import RangerConfig
from agent.config.loader import from_mapping, load_toml
from agent.hardware import HardwareConfig, open_hardware_robot
from agent.types import BodyTwist, Twist3D
from firmware_shims.ranger.emulator import RangerEmulator
from firmware_shims.ranger.wire import read_motion_command
from firmware_shims.xarm.server import COMMAND_PORT, MockServer

CONFIG_PATH = Path(__file__).resolve().parents[1] / "tests" / "e2e" / "hardware_shims.toml"
CHANNEL = "owmm-bench-hardware-trip"


def _first_zero_frame_after(frames: list[tuple[int, bytes]], t0_ns: int) -> int | None:
    for stamp, data in frames:
        m = read_motion_command(data)
        if stamp >= t0_ns and m.linear == 0.0 and m.angular == 0.0 and m.lateral == 0.0:
            return stamp
    return None


def one_trial(config: HardwareConfig, emulator: RangerEmulator, mock: MockServer) -> dict[str, float]:
    emulator.reset()
    mock.controller.reset()
    frames: list[tuple[int, bytes]] = []
    sniffer = can.Bus(interface="virtual", channel=CHANNEL)
    stop = threading.Event()

    def sniff() -> None:
        while not stop.is_set():
            msg = sniffer.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == 0x111:
                frames.append((time.monotonic_ns(), bytes(msg.data)))

    listener = threading.Thread(target=sniff, name="owmm-bench-trip-sniffer", daemon=True)
    listener.start()
    robot = open_hardware_robot(config).open()
    spike_ns = time.monotonic_ns()
    try:
        while emulator.snapshot()["vx"] < 0.15:
            robot.base.set_twist(BodyTwist(0.2, 0.0, 0.0))
            robot.arm.set_ee_twist(Twist3D(vx=0.04), duration_s=0.3)
            time.sleep(0.02)
        spike_ns = mock.inject_spike(0, 6.0, 0.3)
        while not robot.safety.tripped:
            time.sleep(0.0005)
        trip_ns = time.monotonic_ns()
        while abs(emulator.snapshot()["vx"]) > 1e-3:
            time.sleep(0.001)
        still_ns = time.monotonic_ns()
        arm_zero = [s for s, nonzero in mock.controller.command_log(spike_ns) if not nonzero]
        bus_zero = _first_zero_frame_after(frames, spike_ns)
    finally:
        robot.close()
        # The mock's reset keeps a spike running: let it end before the next trial opens the robot.
        time.sleep(max(0.0, 0.35 - (time.monotonic_ns() - spike_ns) * 1e-9))
        stop.set()
        listener.join()
        sniffer.shutdown()
    return {
        "trip_ms": (trip_ns - spike_ns) / 1e6,
        "arm_zero_ms": (arm_zero[0] - spike_ns) / 1e6 if arm_zero else float("nan"),
        "bus_zero_ms": (bus_zero - spike_ns) / 1e6 if bus_zero else float("nan"),
        "base_still_ms": (still_ns - spike_ns) / 1e6,
    }


def main(trials: int = 5) -> None:
    if os.geteuid() != 0:
        print(f"skipped: the xArm mock listens on port {COMMAND_PORT}, which needs root")
        return
    mock = MockServer("127.0.0.9", control_port=30019).start()
    emulator = RangerEmulator(lambda: can.Bus(interface="virtual", channel=CHANNEL)).start()
    data = load_toml(CONFIG_PATH)
    data["arm"]["ip"] = "127.0.0.9"
    config = from_mapping(HardwareConfig, data).resolved(CONFIG_PATH.parent)
    base = dataclasses.replace(config.base, interface="virtual", channel=CHANNEL, stream_rate=50.0)
    config = dataclasses.replace(config, base=base)
    assert isinstance(config.base, RangerConfig)
    try:
        results = [one_trial(config, emulator, mock) for _ in range(trials)]
    finally:
        emulator.stop()
        mock.stop()
    print(f"{trials} trials, base stream {config.base.stream_rate:.0f} Hz, arm report 100 Hz (host)")
    for key in ("trip_ms", "arm_zero_ms", "bus_zero_ms", "base_still_ms"):
        values = [r[key] for r in results]
        print(
            f"spike -> {key[:-3]:<11} median {statistics.median(values):7.1f} ms   max {max(values):7.1f} ms"
        )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_hardware_trip", description=__doc__)
    parser.add_argument("--trials", type=int, default=5)
    main(parser.parse_args().trials)
