"""Flight-recorder figures: its overhead on the 50 Hz base stream, and what a trial costs on disk.

1. Jitter of the Ranger driver's 0x111 stream (virtual bus, in-process emulator, as bench_base), in
   interleaved blocks in one run: no recorder; the recorder at defaults under a trial's load (arm
   currents at the xArm's 100 Hz, fused estimates and wheel odometry at 50 Hz, a 640 x 480 RGB-D frame
   each second, every twist sent); and the same with frames at 10 Hz (a burst the loop never reads).
2. Bytes per trial: one trial of the simulated robot (A1, the expert's action) recorded at defaults,
   per topic; MiB per hour for trials back to back (the recorder is off between trials, so this is
   an upper bound), and the same with the frames counted at the D435's 640 x 480.
"""

from __future__ import annotations

import itertools
import shutil
import statistics
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import numpy as np

from agent.base import ranger_codec as rc
from agent.base.ranger_driver import RangerBase
from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.clock import WallClock
from agent.odometry.ekf import PoseEstimate
from agent.recorder.config import MIB, RecorderConfig
from agent.recorder.recorder import FlightRecorder
from agent.safety import JointCurrents
from agent.taps import NO_TAP, TapHub
from agent.types import BodyTwist, Pose2D
from benchmarks.bench_base import _rig
from firmware_shims.ranger.emulator import EmulatorConfig

BLOCK_S = 6.0
ROUNDS = 2
D435 = CameraIntrinsics(width=640, height=480, fx=615.0, fy=615.0, cx=319.5, cy=239.5)


def _feed(hub: TapHub, stop: threading.Event, frame_hz: float) -> None:
    """What the arm's report thread, the odometry and the loop hand the taps during a trial."""
    clock = hub.clock
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 4.0, (480, 640)).astype(np.float32)
    cov = np.eye(3) * 1e-4
    next_frame = clock.now_ns()
    for k in itertools.count():
        if stop.wait(0.01):
            return
        now = clock.now_ns()
        hub.joint_currents(JointCurrents(now, (0.4, 1.1, 0.9, 0.3, 0.2, 0.1)))
        if k % 2 == 0:
            hub.fused_estimate(PoseEstimate(now, Pose2D(0.1, 0.0, 0.0), BodyTwist(0.2, 0.0, 0.0), cov, True))
        if now >= next_frame:
            hub.camera_frame(RGBDFrame(now, k, rgb, depth, D435))
            next_frame = now + int(1e9 / frame_hz)


@contextmanager
def _recording(base: RangerBase, frame_hz: float | None) -> Iterator[FlightRecorder | None]:
    if frame_hz is None:
        yield None
        return
    folder = Path(tempfile.mkdtemp(prefix="owmm-bench-rec-"))
    hub = TapHub(WallClock())
    recorder = FlightRecorder(RecorderConfig(record="on", folder=folder))
    hub.add(recorder)
    stop = threading.Event()
    feeder = threading.Thread(target=_feed, args=(hub, stop, frame_hz), name="bench-feed", daemon=True)
    try:
        with recorder:
            base.tap = hub
            recorder.trial_started(run_dir=folder, run_id="bench", trial_index=0, stamp_ns=hub.now_ns())
            feeder.start()
            yield recorder
            stop.set()
            feeder.join()
            recorder.trial_aborted(hub.now_ns(), "benchmark block over")
    finally:
        stop.set()
        base.tap = NO_TAP
        shutil.rmtree(folder, ignore_errors=True)


def _block(base: RangerBase, sniffer: can.BusABC, seconds: float) -> list[float]:
    """0x111 receive stamps while the loop sets a twist and polls the wheel odometry at 50 Hz."""
    stamps: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        base.set_twist(BodyTwist(0.2, 0.0, 0.0))
        base.wheel_odometry()
        deadline = time.monotonic() + 0.02
        while (left := deadline - time.monotonic()) > 0:
            msg = sniffer.recv(timeout=left)
            if msg is not None and msg.arbitration_id == rc.ID_MOTION_COMMAND:
                stamps.append(msg.timestamp)
    return stamps


def _jitter_text(label: str, periods: list[float], period_s: float, extra: str = "") -> str:
    jitter_ms = sorted(abs(p - period_s) * 1e3 for p in periods)
    p50 = statistics.median(jitter_ms)
    p99 = jitter_ms[int(0.99 * (len(jitter_ms) - 1))]
    return (
        f"{label:<34} {len(periods):>5} periods, |jitter| p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
        f"max {jitter_ms[-1]:.3f} ms{extra}"
    )


def bench_stream_jitter() -> None:
    conditions: dict[str, float | None] = {
        "recorder off": None,
        "recorder on, a frame a second": 1.0,
        "recorder on, frames at 10 Hz": 10.0,
    }
    periods: dict[str, list[float]] = {name: [] for name in conditions}
    counts: dict[str, Counter[str]] = {name: Counter() for name in conditions}
    with _rig(EmulatorConfig()) as (_, base, channel):
        sniffer = can.Bus(interface="virtual", channel=channel)
        try:
            for _ in range(ROUNDS):  # interleaved: a drift of the machine's load hits every condition
                for name, frame_hz in conditions.items():
                    with _recording(base, frame_hz) as recorder:
                        stamps = _block(base, sniffer, BLOCK_S)
                    periods[name] += [b - a for a, b in itertools.pairwise(stamps)]
                    if recorder is not None:
                        s = recorder.stats
                        counts[name].update(written=s.written, dropped=s.dropped, errors=s.errors)
        finally:
            sniffer.shutdown()
    period_s = 1.0 / base.config.stream_rate
    print(f"0x111 stream at {base.config.stream_rate:.0f} Hz, {ROUNDS} x {BLOCK_S:.0f} s per condition:")
    for name in conditions:
        c = counts[name]
        extra = f" (written {c['written']}, dropped {c['dropped']}, errors {c['errors']})" if c else ""
        print("  " + _jitter_text(name, periods[name], period_s, extra))


def bench_bytes_per_trial() -> None:
    from agent.adapters import attach_flight_recorder, build_adaptation_loop  # noqa: PLC0415
    from agent.config import AgentConfig  # noqa: PLC0415
    from agent.loop import LoopConfig, PrivilegedGraspTargets  # noqa: PLC0415
    from agent.primitives import PrimitiveConfig  # noqa: PLC0415
    from agent.recorder.inspect import bag_topics  # noqa: PLC0415
    from agent.rewards.oracle import SimOracleRewardSource  # noqa: PLC0415
    from agent.trials import TrialStore  # noqa: PLC0415
    from harness.catalogue import get_object  # noqa: PLC0415
    from harness.experiments.simrobot import open_practice_robot  # noqa: PLC0415
    from harness.expert import expert_action  # noqa: PLC0415
    from tests.loop.fakes import ScriptedPolicy  # noqa: PLC0415

    action = expert_action(get_object("A1"), PrimitiveConfig(), np.random.default_rng(0))
    config = AgentConfig(
        adapt=LoopConfig(iterations=1, rollouts_per_iteration=1, seed=3),
        recorder=RecorderConfig(record="on"),  # every other setting at its default
    )
    with tempfile.TemporaryDirectory(prefix="owmm-bench-bag-") as tmp:
        run_dir = Path(tmp) / "run"
        robot = open_practice_robot("A1", seed=3)
        recorder = attach_flight_recorder(robot, config)
        assert recorder is not None
        wall = time.perf_counter()
        with recorder, robot, SimOracleRewardSource(robot.sim) as reward:  # type: ignore[arg-type]
            build_adaptation_loop(
                robot,
                config=config,
                object_id="A1",
                run_dir=run_dir,
                policy=ScriptedPolicy([action]),  # type: ignore[arg-type]
                reward_source=reward,
                grasp_targets=PrivilegedGraspTargets(),
            ).run()
        wall = time.perf_counter() - wall
        record = TrialStore.open_existing(run_dir).load_trial(0)
        bags = [run_dir / b for b in record.bags]
        total = sum(f.stat().st_size for b in bags for f in b.iterdir() if f.is_file())
        topics = [t for b in bags for t in bag_topics(b)]
        frame = record.start_rgb.shape
    trial_s = (record.ended_ns - record.started_ns) * 1e-9
    frames = sum(t.messages for t in topics if t.topic == "/camera/color/image_raw")
    image_bytes = frames * frame[0] * frame[1] * (3 + 4)
    d435_bytes = total - image_bytes + frames * 640 * 480 * (3 + 4)
    print(
        f"one sim trial (A1, expert action, reward {record.reward}): {trial_s:.1f} s on its clock "
        f"({wall:.1f} s wall), {len(bags)} bag(s), {total:,} B ({total / MIB:.2f} MiB)"
    )
    for t in topics:
        print(f"  {t.topic:<42}{t.messages:>7}  {t.msgtype}")
    print(
        f"  MiB per hour, trials back to back: {total / MIB / trial_s * 3600:,.0f} at the sim's "
        f"{frame[1]} x {frame[0]} frames; {d435_bytes / MIB / trial_s * 3600:,.0f} with the same "
        f"{frames} frames at 640 x 480 ({d435_bytes / MIB:.1f} MiB per trial, computed, not recorded)"
    )


def main() -> None:
    bench_stream_jitter()
    bench_bytes_per_trial()


if __name__ == "__main__":
    main()
