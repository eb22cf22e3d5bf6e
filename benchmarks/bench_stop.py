"""SIGTERM while `owmm adapt` drives the hardware backend against the firmware shims: how long until the
base's 0x111 stream is all zeros, until the arm's last velocity command is zero, and until the
process has closed its devices and exited (issue 20: aims 100 ms to zeros, 2 s to closed).

The shims and the configuration are bench_memory's (the Ranger emulator on python-can's udp_multicast
bus, the xArm mock on a loopback address; root and msgpack needed). Each run: start `owmm adapt`,
wait for the base to move (a non-zero 0x111 on the bus, read by a listener of our own), send SIGTERM,
then read the bus, the mock's command log (stamped on the same monotonic clock) and the exit time.
`OWMM_STOP_RUNS` sets how many runs (default 3); every run is reported.
"""

from __future__ import annotations

import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can

from benchmarks.bench_memory import (
    REPO,
    _adapt_argv,
    _run,
    _shims,
    hardware_unavailable,
)
from firmware_shims.ranger.wire import read_motion_command
from firmware_shims.rig import ShimRig
from firmware_shims.xarm.server import ControlClient

MOTION_ID = 0x111
RIG = ShimRig()  # bench_memory's shims run on the rig's defaults


def _is_zero(data: bytes) -> bool:
    m = read_motion_command(data)
    return m.linear == 0.0 and m.angular == 0.0 and m.lateral == 0.0


def _one_stop(folder: Path, run: int) -> dict[str, float] | str:
    """Latencies (ms) from the signal, or why the run gave none."""
    bus = can.Bus(interface="udp_multicast", channel=RIG.can_channel, receive_own_messages=False)
    argv = ["--config", str(folder / "agent.toml"), *_adapt_argv(folder, f"run-stop-{run}"),
            "--hardware-config", str(folder / "hardware.toml")]  # fmt: skip
    child = subprocess.Popen(
        [sys.executable, "-m", "agent", *argv], cwd=REPO, stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[tuple[int, str]] = []  # (monotonic ns read, log line): when each line came

    def read_log() -> None:
        assert child.stderr is not None
        for line in child.stderr:
            lines.append((time.monotonic_ns(), line))

    reader = threading.Thread(target=read_log, name="bench-stop-log", daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 300.0
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is not None and msg.arbitration_id == MOTION_ID and not _is_zero(bytes(msg.data)):
                break
            if child.poll() is not None:
                return f"owmm adapt exited {child.returncode} before the base moved"
        else:
            return "the base never moved"
        sent_ns = time.monotonic_ns()
        child.send_signal(signal.SIGTERM)
        frames: list[tuple[int, bool]] = []  # (monotonic ns read, all zero?)
        while child.poll() is None or time.monotonic_ns() - sent_ns < 1_000_000_000:
            msg = bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == MOTION_ID:
                frames.append((time.monotonic_ns(), _is_zero(bytes(msg.data))))
            if time.monotonic_ns() - sent_ns > 60_000_000_000:
                child.kill()
                return "owmm adapt did not exit within 60 s of SIGTERM"
        exited_ns = time.monotonic_ns()  # within one 50 ms poll of the exit
        arm = ControlClient(RIG.xarm_ip).call("command_log", since_ns=sent_ns - 5_000_000_000)
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
        reader.join(10.0)
        bus.shutdown()
    if child.returncode != 128 + signal.SIGTERM:
        return f"exit status {child.returncode}, not {128 + signal.SIGTERM}"
    nonzero_after = [t for t, zero in frames if not zero]
    first_zero = next((t for t, zero in frames if zero and t > max(nonzero_after, default=0)), None)
    if first_zero is None:
        return "no zero 0x111 after the signal"
    arm_zero = [stamp for stamp, nonzero in arm if not nonzero and stamp >= sent_ns]
    closed = [t for t, line in lines if "robot closed:" in line]
    return {
        "base zeros": (first_zero - sent_ns) * 1e-6,
        "arm zero": (min(arm_zero) - sent_ns) * 1e-6 if arm_zero else float("nan"),
        "devices closed": (closed[0] - sent_ns) * 1e-6 if closed else float("nan"),
        "exited": (exited_ns - sent_ns) * 1e-6,
    }


def main() -> None:
    why_not = hardware_unavailable()
    if why_not is not None:
        print(f"SIGTERM on the hardware backend: skipped ({why_not})")
        return
    runs = int(os.environ.get("OWMM_STOP_RUNS", "3"))
    folder = Path(tempfile.mkdtemp(prefix="owmm-bench-stop-"))
    try:
        _run("prepare", folder)
        print(
            f"SIGTERM while the base moves, owmm adapt on the hardware backend against the shims, {runs} runs"
        )
        print("ms after the signal: the base's 0x111 all zeros / the arm's first zero command /")
        print('    the "robot closed" log line (every device closed) / the process exited')
        results: list[dict[str, float]] = []
        with _shims(folder):
            for run in range(runs):
                got = _one_stop(folder, run)
                if isinstance(got, str):
                    print(f"    run {run}: no figure: {got}")
                    continue
                results.append(got)
                print("    run {}: {:7.1f} / {:7.1f} / {:7.1f} / {:7.1f}".format(run, *got.values()))
        for key in ("base zeros", "arm zero", "devices closed", "exited"):
            values = [r[key] for r in results if r[key] == r[key]]  # NaN: no zero command logged
            if values:
                print(f"{key:>14}: median {statistics.median(values):7.1f} ms, max {max(values):7.1f} ms")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
