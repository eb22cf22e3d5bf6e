"""xArm driver on loopback against the mock process: command round trip, spike-to-stop, command rate."""

from __future__ import annotations

import logging
import statistics
import threading
import time

from agent.arm.xarm import XArm, XArmConfig
from agent.safety import SafetyMonitor
from agent.types import Twist3D
from firmware_shims.xarm.process import start_mock
from firmware_shims.xarm.server import ControlClient

MOCK_IP = "127.0.7.9"
COMMAND_PERIOD_S = 0.01  # the agent's velocity command rate in the spike trials (100 Hz)
REPORT_PERIOD_S = 0.01  # the real-time report (30003)


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def _round_trips(arm: XArm, n: int) -> list[float]:
    out = []
    twist = Twist3D(vx=0.005)
    for i in range(n):
        start = time.perf_counter()
        arm.set_ee_twist(twist if i % 2 else Twist3D(vx=-0.005), duration_s=0.05)
        out.append(time.perf_counter() - start)
    arm.stop()
    return out


def _spike_trial(arm: XArm, safety: SafetyMonitor, control: ControlClient) -> tuple[float, float]:
    """(spike -> last nonzero command, spike -> first zero command) in s, both as the mock received them."""
    safety.reset()
    stop = threading.Event()

    def command_loop() -> None:
        next_t = time.perf_counter()
        while not stop.is_set():
            try:
                arm.set_ee_twist(Twist3D(vy=0.01), duration_s=0.1)
            except Exception:  # the trip refuses motion from here on: that is the point
                return
            next_t += COMMAND_PERIOD_S
            time.sleep(max(0.0, next_t - time.perf_counter()))

    loop = threading.Thread(target=command_loop, name="owmm-bench-arm-commands")
    loop.start()
    time.sleep(0.1)
    start_ns = control.call("spike", joint=1, amps=30.0, duration_s=0.05)["start_ns"]
    deadline = time.monotonic() + 1.0
    while not safety.tripped and time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(0.05)
    stop.set()
    loop.join()
    log = control.call("command_log", since_ns=start_ns)
    nonzero = [t for t, moving in log if moving]
    zero = [t for t, moving in log if not moving]
    last_nonzero = (max(nonzero) - start_ns) * 1e-9 if nonzero else 0.0
    first_zero = (min(zero) - start_ns) * 1e-9 if zero else float("inf")
    time.sleep(0.1)  # let the spike end before the next trial
    return last_nonzero, first_zero


def main() -> None:
    logging.getLogger("agent").setLevel(logging.ERROR)  # 20 deliberate trips would log 20 warnings
    mock = start_mock(MOCK_IP)
    try:
        safety = SafetyMonitor([5.0] * 6)
        with XArm(XArmConfig(ip=MOCK_IP), safety=safety) as arm:
            control = mock.control
            rtt = _round_trips(arm, 2000)
            print(
                f"command round trip (set_ee_twist -> reg 82 -> reply), n={len(rtt)}: "
                f"p50 {_percentile(rtt, 0.5) * 1e3:.2f} ms, p99 {_percentile(rtt, 0.99) * 1e3:.2f} ms, "
                f"max {max(rtt) * 1e3:.2f} ms (target p99 < 10 ms)"
            )
            api = arm._api  # the bare SDK call, for comparison
            bare = []
            for _ in range(1000):
                start = time.perf_counter()
                api.get_state()
                bare.append(time.perf_counter() - start)
            print(
                f"bare SDK get_state round trip, n={len(bare)}: p50 {_percentile(bare, 0.5) * 1e3:.2f} ms, "
                f"p99 {_percentile(bare, 0.99) * 1e3:.2f} ms"
            )
            start = time.perf_counter()
            count = 0
            while time.perf_counter() - start < 3.0:
                arm.set_ee_twist(Twist3D(vz=0.002 if count % 2 else -0.002), duration_s=0.05)
                count += 1
            arm.stop()
            rate = count / (time.perf_counter() - start)
            print(f"sustained command rate (back to back, 3 s): {rate:.0f} commands/s")
            trials = [_spike_trial(arm, safety, control) for _ in range(20)]
            last_nonzero_ms = [t[0] * 1e3 for t in trials]
            first_zero_ms = [t[1] * 1e3 for t in trials]
            budget_ms = (REPORT_PERIOD_S + COMMAND_PERIOD_S) * 1e3
            print(
                f"spike -> last nonzero velocity command at the mock (0 = none after the spike), "
                f"n={len(trials)}: median {statistics.median(last_nonzero_ms):.1f} ms, "
                f"max {max(last_nonzero_ms):.1f} ms (target <= report + command period = {budget_ms:.0f} ms)"
            )
            print(
                f"spike -> zero velocity command at the mock: "
                f"median {statistics.median(first_zero_ms):.1f} ms, "
                f"max {max(first_zero_ms):.1f} ms; within {budget_ms:.0f} ms in "
                f"{sum(t <= budget_ms for t in first_zero_ms)}/{len(first_zero_ms)} trials"
            )
    finally:
        mock.stop()


if __name__ == "__main__":
    main()
