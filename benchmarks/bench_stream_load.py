"""The 0x111 stream's period jitter while the policy's inference and the perception geometry run flat out
in the same process, for the thread stream and the kernel (CAN_BCM) stream, on python-can's virtual
bus and on a kernel vcan0.

The virtual bus has no broadcast manager, so only the thread stream runs there; its emulator is in the
process too. On vcan0 the emulator is a process of its own, as the base's firmware is, and each frame's
time is the kernel's receive stamp. On a host whose kernel has no CAN, the vcan0 half runs inside the
guest kernel of tests/vcan/run.py (QEMU TCG: its user code is about 5x slower than this machine's, so
the load there is heavier relative to the stream), in the same `make bench` run.
"""

from __future__ import annotations

import itertools
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np

from agent.base import ranger_codec as rc
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.perception.grasp import PerceptionConfig, perceive_grasp
from agent.perception.segmentation import SegmentationMasks
from agent.policy import PolicyConfig, PolicyTrainer, TrainerConfig
from agent.types import BodyTwist
from benchmarks.bench_policy import _camera_frame, _demo
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from firmware_shims.ranger.process import EmulatorProcess
from tests.perception.scenes import render_scene

SECONDS = 10.0
INNER = "OWMM_BENCH_STREAM_VCAN_ONLY"  # set for the run inside the guest


def _policy_step() -> Callable[[], None]:
    """One batch-1 sample of a version-0 policy from a D435-sized RGB-D frame (bench_policy's)."""
    rng = np.random.default_rng(0)
    folder = tempfile.mkdtemp(prefix="owmm-bench-")
    trainer = PolicyTrainer(PolicyConfig(), TrainerConfig(bc_max_epochs=1), Path(folder))
    trainer.train_bc([_demo(rng, k) for k in range(4)])
    rgb, depth = _camera_frame(rng)
    return lambda: (trainer.policy.sample(rgb, depth), None)[1]


def _perception_step() -> Callable[[], None]:
    """The grasp geometry (door plane, handle point, standoff) on one rendered door scene."""
    scene = render_scene("C", distance_m=1.0, angle_rad=0.2, seed=1)
    masks = SegmentationMasks(door=scene.door_mask, handle=scene.handle_mask, source="ground_truth")
    config = PerceptionConfig()
    return lambda: (perceive_grasp(scene.frame, masks, scene.truth.T_base_cam, config), None)[1]


@contextmanager
def _load(steps: dict[str, Callable[[], None]]) -> Iterator[dict[str, int]]:
    """Each step in a loop of its own thread while the block runs; yields the counts done."""
    counts = dict.fromkeys(steps, 0)
    stop = threading.Event()

    def loop(name: str, step: Callable[[], None]) -> None:
        while not stop.is_set():
            step()
            counts[name] += 1

    threads = [threading.Thread(target=loop, args=item, daemon=True) for item in steps.items()]
    for thread in threads:
        thread.start()
    try:
        yield counts
    finally:
        stop.set()
        for thread in threads:
            thread.join()


def _jitter_line(label: str, stamps: list[float], period: float, counts: dict[str, int]) -> str:
    periods = [b - a for a, b in itertools.pairwise(stamps)]
    jitter_ms = sorted(abs(p - period) * 1e3 for p in periods)
    p99 = jitter_ms[math.floor(0.99 * (len(jitter_ms) - 1))]
    load = ", ".join(f"{n / SECONDS:.0f} {name}/s" for name, n in counts.items()) or "no load"
    return (
        f"{label:<34} {len(periods)} periods, |jitter| p50 {statistics.median(jitter_ms):.3f} ms, "
        f"p99 {p99:.3f} ms, max {jitter_ms[-1]:.3f} ms ({load})"
    )


def _measure(base: RangerBase, sniffer: can.BusABC) -> list[float]:
    """Refresh a slow forward command at the agent's 20 Hz for SECONDS; the 0x111 frames' stamps."""
    stamps: list[float] = []
    end = time.monotonic() + SECONDS
    while time.monotonic() < end:
        base.set_twist(BodyTwist(0.05, 0.0, 0.0))
        deadline = time.monotonic() + 0.05
        while (left := deadline - time.monotonic()) > 0:
            msg = sniffer.recv(timeout=left)
            if msg is not None and msg.arbitration_id == rc.ID_MOTION_COMMAND:
                stamps.append(msg.timestamp)
    base.set_twist(BodyTwist())
    return stamps


def _stream_figure(
    label: str, base: RangerBase, sniffer: can.BusABC, steps: dict[str, Callable[[], None]]
) -> None:
    """One line of jitter figures: the stream measured with `steps` looping beside it."""
    try:
        with _load(steps) as counts:
            stamps = _measure(base, sniffer)
    finally:
        sniffer.shutdown()
    print(_jitter_line(label, stamps, base._period, counts), flush=True)


def _virtual(steps: dict[str, Callable[[], None]]) -> None:
    for loaded in (False, True):
        emulator = RangerEmulator(
            lambda: can.Bus(interface="virtual", channel="bench-load"), config=EmulatorConfig()
        )
        with emulator, RangerBase(RangerConfig(interface="virtual", channel="bench-load")) as base:
            sniffer = can.Bus(interface="virtual", channel="bench-load")
            label = f"virtual bus, thread{', loaded' if loaded else ''}:"
            _stream_figure(label, base, sniffer, steps if loaded else {})


def _vcan(steps: dict[str, Callable[[], None]]) -> None:
    emulator = EmulatorProcess.start(["--interface", "socketcan", "--channel", "vcan0"])
    try:
        for stream, loaded in itertools.product(("thread", "kernel"), (False, True)):
            emulator.reset()
            config = RangerConfig(interface="socketcan", channel="vcan0", command_stream=stream)  # type: ignore[arg-type]
            with RangerBase(config) as base:
                sniffer = can.Bus(
                    interface="socketcan", channel="vcan0", can_filters=[{"can_id": 0x111, "can_mask": 0x7FF}]
                )
                label = f"vcan0, {stream}{', loaded' if loaded else ''}:"
                _stream_figure(label, base, sniffer, steps if loaded else {})
        for check in ("flag", "correct"):
            emulator.reset()
            _odometry_error(emulator, steps, check)
    finally:
        emulator.close()


def _odometry_error(emulator: EmulatorProcess, steps: dict[str, Callable[[], None]], check: str) -> None:
    """Drive 1 m by the odometry at 0.25 m/s with the load running, stop, and compare with the truth."""
    config = RangerConfig(interface="socketcan", channel="vcan0", odometer_check=check)  # type: ignore[arg-type]
    with RangerBase(config) as base, _load(steps):
        while base.wheel_odometry().pose.x < 1.0:
            base.set_twist(BodyTwist(0.25, 0.0, 0.0))
            time.sleep(0.05)
        while True:  # zero until the emulated base stands, then until 0x221 says so too
            base.set_twist(BodyTwist())
            truth = emulator.snapshot()
            if truth["vx"] == 0.0 and base.wheel_odometry().twist.is_zero():
                break
            time.sleep(0.05)
        time.sleep(0.5)  # the last 0x311 after the standstill
        pose, stats = base.wheel_odometry().pose, base.state().stats
    error = abs(pose.x - truth["x"])
    print(
        f"vcan0, loaded, odometer_check = {check:<8} 1 m drive: odometry {pose.x:.4f} m, truth "
        f"{truth['x']:.4f} m, error {error * 1e3:.1f} mm ({100 * error / truth['x']:.2f} %); "
        f"{stats.odometer_disagreements} of {stats.odometer_windows} windows disagreed, "
        f"{stats.integration_gaps} gaps",
        flush=True,
    )


def _host_has_can() -> bool:
    try:
        socket.if_nametoindex("vcan0")
    except OSError:
        return False
    return True


def main() -> None:
    steps = {"policy samples": _policy_step(), "grasp geometries": _perception_step()}
    print(
        f"{SECONDS:.0f} s each; load = the policy's sample() and perceive_grasp in loops of their own threads"
    )
    if os.environ.get(INNER) != "1":
        _virtual(steps)
    if _host_has_can():
        _vcan(steps)
        return
    print("vcan0: this kernel has no CAN; running that half in the guest of tests/vcan/run.py", flush=True)
    runner = Path(__file__).resolve().parents[1] / "tests/vcan/run.py"
    command = [sys.executable, str(runner), "--exec", sys.executable, "-m", "benchmarks", "bench_stream_load"]
    done = subprocess.run(
        command, env={**os.environ, INNER: "1"}, check=False, capture_output=True, text=True
    )
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith(("vcan0", "[vcan-runner] route", "10 s"))]
    print("\n".join(lines) or done.stdout[-2000:])
    if done.returncode != 0:
        raise RuntimeError(f"the guest run exited {done.returncode}")


if __name__ == "__main__":
    main()
