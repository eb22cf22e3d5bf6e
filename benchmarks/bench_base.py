"""Ranger base figures: codec decode throughput, frames lost at full emulator rate, 50 Hz stream jitter,
and the time from the last command refresh to the first zero frame (virtual bus, in-process emulator)."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can

from agent.base import ranger_codec as rc
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.types import BodyTwist
from firmware_shims.ranger import wire
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator

_channels = itertools.count()


def _feedback_mix() -> list[tuple[int, bytes]]:
    """One 20 ms period of what the emulator sends at its default rates (actuator frames included)."""
    frames = [
        (0x211, wire.system_state(0, 1, 26.0, 0, 7)),
        (0x221, wire.motion_state(0.25, 0.0, 0.0, 0.1)),
        (0x231, wire.light_state(wire.HostLights(0, 0, 0, 0, 0), 3)),
        (0x241, wire.rc_state((2, 2, 2, 2), (0, 0, 0, 0), 0, 9)),
        (0x271, wire.four_int16_milli((0.1, 0.1, -0.1, -0.1))),
        (0x281, wire.four_int16_milli((0.25, 0.25, 0.25, 0.25))),
        (0x291, wire.motion_mode_state(0, False)),
        (0x311, wire.odometry(12345, 12340)),
        (0x361, wire.bms_basic(87, 98, 25.2, -1.5, 27.5)),
    ]
    frames += [(0x251 + i, wire.actuator_high_speed(100.0, 1.5, 65536 * i)) for i in range(8)]
    frames += [(0x261 + i, wire.actuator_low_speed(26.0, 31, 32, 0x40)) for i in range(8)]
    return frames


def bench_decode(n: int = 200_000) -> None:
    mix = _feedback_mix()
    frames = [mix[i % len(mix)] for i in range(n)]
    start = time.perf_counter()
    for can_id, data in frames:
        rc.decode_frame(can_id, data)
    codec_rate = n / (time.perf_counter() - start)
    print(f"codec decode_frame:             {codec_rate:>10,.0f} frames/s (one core, {n:,} frames)")

    # The driver's whole receive path (decode + state update + odometry), without the bus.
    base = RangerBase(RangerConfig(interface="virtual", channel="bench-ingest"))
    messages = [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in frames[: n // 4]]
    t0 = time.monotonic_ns()
    start = time.perf_counter()
    for k, msg in enumerate(messages):
        base._ingest(msg, t0 + k * 200_000)
    ingest_rate = len(messages) / (time.perf_counter() - start)
    print(f"driver ingest (decode + state): {ingest_rate:>10,.0f} frames/s (target >= 20,000)")


@contextmanager
def _rig(
    emulator_config: EmulatorConfig, **driver: object
) -> Iterator[tuple[RangerEmulator, RangerBase, str]]:
    channel = f"bench-base-{next(_channels)}"
    emulator = RangerEmulator(lambda: can.Bus(interface="virtual", channel=channel), config=emulator_config)
    with emulator:
        base = RangerBase(RangerConfig(interface="virtual", channel=channel, **driver))  # type: ignore[arg-type]
        with base:
            yield emulator, base, channel


def bench_lost_frames(seconds: float = 4.0) -> None:
    for label, config in (
        ("default emulator rates", EmulatorConfig()),
        (
            "rates x5 (~ a saturated 500 kbit/s bus)",
            EmulatorConfig(
                main_rate_hz=250.0, actuator_rate_hz=250.0, driver_rate_hz=50.0, bms_rate_hz=25.0, tick=0.0005
            ),
        ),
    ):
        # Unfiltered: every frame the emulator sends is one the driver must read.
        with _rig(config, receive_filter=False) as (emulator, base, _):
            time.sleep(0.5)
            # Both counts taken with the bus quiet and the driver's queue drained, so no frame in
            # flight is counted on one side only (that would hide as many lost frames).
            emulator.set_fault("silent", True)
            time.sleep(0.3)
            sent0, received0 = emulator.stats.frames_sent, base.state().stats.frames_received
            emulator.set_fault("silent", False)
            time.sleep(seconds)
            emulator.set_fault("silent", True)
            time.sleep(0.3)
            sent = emulator.stats.frames_sent - sent0
            received = base.state().stats.frames_received - received0
            stats = base.state().stats
        # Frames the emulator sent in the window that the driver never counted (negative: a miscount).
        lost = sent - received
        print(
            f"lost frames, {label}: {lost} of {sent:,} ({sent / seconds:,.0f} frames/s); "
            f"malformed {stats.codec_errors}, unknown {stats.unknown_ids}"
        )


def bench_stream_jitter(seconds: float = 10.0, **driver: object) -> None:
    with _rig(EmulatorConfig(), **driver) as (_, base, channel):
        sniffer = can.Bus(interface="virtual", channel=channel)
        try:
            stamps: list[float] = []
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
                deadline = time.monotonic() + 0.05
                while (left := deadline - time.monotonic()) > 0:
                    msg = sniffer.recv(timeout=left)
                    if msg is not None and msg.arbitration_id == rc.ID_MOTION_COMMAND:
                        stamps.append(msg.timestamp)
        finally:
            sniffer.shutdown()
    period = 1.0 / base.config.stream_rate
    periods = [b - a for a, b in itertools.pairwise(stamps)]
    jitter_ms = sorted(abs(p - period) * 1e3 for p in periods)
    p50 = statistics.median(jitter_ms)
    p99 = jitter_ms[int(0.99 * (len(jitter_ms) - 1))]
    print(
        f"0x111 stream at {base.config.stream_rate:.0f} Hz {driver or ''}: {len(periods)} periods, mean "
        f"{statistics.fmean(periods) * 1e3:.3f} ms, |jitter| p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
        f"max {jitter_ms[-1]:.3f} ms (target p99 <= 2 ms)"
    )


def bench_hold_to_zero(trials: int = 20) -> None:
    with _rig(EmulatorConfig()) as (_, base, channel):
        sniffer = can.Bus(interface="virtual", channel=channel)
        latencies = []
        try:
            for _ in range(trials):
                refreshed = time.time()
                base.set_twist(BodyTwist(0.2, 0.0, 0.0))
                seen_motion = False
                while True:
                    msg = sniffer.recv(timeout=2.0)
                    assert msg is not None, "the stream stopped"
                    if msg.arbitration_id != rc.ID_MOTION_COMMAND or msg.timestamp < refreshed:
                        continue
                    if any(msg.data):
                        seen_motion = True
                    elif seen_motion:
                        latencies.append(msg.timestamp - refreshed)
                        break
                time.sleep(0.05)
        finally:
            sniffer.shutdown()
    hold, period = base.config.hold_time, 1.0 / base.config.stream_rate
    print(
        f"last refresh -> first zero frame: median {statistics.median(latencies) * 1e3:.1f} ms, "
        f"max {max(latencies) * 1e3:.1f} ms over {trials} trials "
        f"(target <= hold {hold * 1e3:.0f} ms + one period {period * 1e3:.0f} ms)"
    )


def main() -> None:
    bench_decode()
    bench_lost_frames()
    bench_stream_jitter()
    bench_stream_jitter(stream_priority=10)
    bench_hold_to_zero()


if __name__ == "__main__":
    main()
