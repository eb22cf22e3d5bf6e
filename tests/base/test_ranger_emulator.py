"""The emulator on its own, driven with raw frames: host-frame reactions, watchdog, schedule, model hook."""

from __future__ import annotations

import itertools
import json
import socket
import time
from collections.abc import Iterator

import can
import pytest

from agent.base import ranger_codec as rc
from firmware_shims.ranger.control import serve_tcp
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from firmware_shims.ranger.model import AchievedMotion, CommandedMotion
from tests.base.rig import wait_until

pytestmark = pytest.mark.unit

TIMEOUT = 30.0  # s for an awaited event: generous for a loaded machine, returns as soon as it happens
_channels = itertools.count()


class Host:
    """A bare host node: sends raw frames, collects decoded replies."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def send(self, frame: rc.CanFrame) -> None:
        self.bus.send(can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=False))

    def collect(self, can_id: int, count: int) -> list[can.Message]:
        found: list[can.Message] = []
        deadline = time.monotonic() + TIMEOUT
        while len(found) < count:
            msg = self.bus.recv(timeout=TIMEOUT)
            assert msg is not None
            assert time.monotonic() < deadline, f"only {len(found)} of {count} 0x{can_id:03X} frames arrived"
            if msg.arbitration_id == can_id:
                found.append(msg)
        return found


@pytest.fixture
def channel() -> str:
    return f"ranger-emu-{next(_channels)}"


@pytest.fixture
def host(channel: str) -> Iterator[Host]:
    h = Host(channel)
    yield h
    h.bus.shutdown()


def _emulator(channel: str, **kwargs: object) -> RangerEmulator:
    return RangerEmulator(lambda: can.Bus(interface="virtual", channel=channel), **kwargs)  # type: ignore[arg-type]


@pytest.fixture
def emulator(channel: str, host: Host) -> Iterator[RangerEmulator]:
    with _emulator(channel) as emu:
        yield emu


def _enable(host: Host, emulator: RangerEmulator) -> None:
    host.send(rc.encode_control_mode(rc.ControlMode.CAN))
    wait_until(lambda: emulator.snapshot()["control_mode"] == 1, TIMEOUT, "CAN control")


def test_standby_ignores_motion_commands(host: Host, emulator: RangerEmulator) -> None:
    host.send(rc.encode_motion_command(0.3, 0.0, 0.0, 0.0))
    host.send(rc.encode_control_mode(rc.ControlMode.STANDBY))
    wait_until(lambda: emulator.stats.host_frames >= 2, TIMEOUT, "both frames")
    assert emulator.stats.motion_commands == 0
    assert emulator.snapshot()["vx"] == 0.0


def test_command_watchdog_stops_the_base_after_500_ms(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    host.send(rc.encode_motion_command(0.3, 0.0, 0.0, 0.0))
    # x, not vx: the distance stays after the watchdog stops the base, so a slow poll cannot miss it
    wait_until(lambda: emulator.snapshot()["x"] > 0.0, TIMEOUT, "motion")
    wait_until(lambda: emulator.stats.watchdog_expiries == 1, TIMEOUT, "the watchdog")
    wait_until(lambda: emulator.snapshot()["vx"] == 0.0, TIMEOUT, "standstill")


def test_mode_command_raises_the_changing_flag_then_clears_it(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    host.send(rc.encode_motion_mode(rc.MotionMode.SPIN))
    states = []
    while not states or states[-1].changing or not any(s.changing for s in states):
        (msg,) = host.collect(rc.ID_MOTION_MODE_STATE, 1)
        states.append(rc.decode_frame(msg.arbitration_id, msg.data))
    assert states[-1] == rc.MotionModeState(rc.MotionMode.SPIN, False)


def test_ascii_version_query_gets_at_least_ten_frames(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    host.send(rc.encode_version_request_ascii())
    frames = host.collect(rc.ID_VERSION_ASCII, 10)
    assert all(len(f.data) == 8 for f in frames)


def test_manual_version_query_gets_0x41a(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    host.send(rc.encode_version_request())
    (frame,) = host.collect(rc.ID_VERSION_RESPONSE, 1)
    assert isinstance(rc.decode_frame(frame.arbitration_id, frame.data), rc.VersionInfo)


def test_every_feedback_frame_is_published_with_dlc_8(host: Host, emulator: RangerEmulator) -> None:
    dlcs: dict[int, set[int]] = {}  # every DLC seen per ID, not only the last one
    expected = {0x211, 0x221, 0x231, 0x241, 0x271, 0x281, 0x291, 0x311, 0x361, 0x362}
    expected |= set(range(0x251, 0x259)) | set(range(0x261, 0x269))
    deadline = time.monotonic() + TIMEOUT
    while not expected <= set(dlcs):
        missing = sorted(hex(i) for i in expected - set(dlcs))
        assert time.monotonic() < deadline, f"never published: {missing}"
        msg = host.bus.recv(timeout=TIMEOUT)
        assert msg is not None
        dlcs.setdefault(msg.arbitration_id, set()).add(msg.dlc)
    assert {can_id: seen for can_id, seen in dlcs.items() if seen != {8}} == {}
    assert 0x151 not in dlcs  # never the V1 marker


def test_schedule_never_leaves_the_bus_quiet_for_10_ms(channel: str) -> None:
    emu = _emulator(channel)
    slots = sorted(p.next_due % 0.02 for p in emu._schedule(0.0) if p.period <= 0.02)
    gaps = [b - a for a, b in itertools.pairwise([*slots, slots[0] + 0.02])]
    assert max(gaps) < 0.010


def test_clear_errors_frame_clears_a_latched_motor_fault(host: Host, emulator: RangerEmulator) -> None:
    emulator.set_fault("motor_fault", 3)
    assert emulator.snapshot()["vehicle_state"] == 2
    _enable(host, emulator)
    host.send(rc.encode_clear_errors(0))
    wait_until(lambda: emulator.snapshot()["vehicle_state"] == 0, TIMEOUT, "the fault to clear")


def test_releasing_rc_override_needs_a_new_enable(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    emulator.set_fault("rc_override", True)
    emulator.set_fault("rc_override", False)
    assert emulator.snapshot()["control_mode"] == 0


class ConstantModel:
    """A stand-in for the pybullet hook: always reports 0.1 m/s forward."""

    def __init__(self) -> None:
        self.calls: list[CommandedMotion] = []

    def step(self, commanded: CommandedMotion, dt: float) -> AchievedMotion:
        self.calls.append(commanded)
        return AchievedMotion(0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0)

    def reset(self) -> None:
        self.calls.clear()


def test_motion_model_hook_owns_the_reported_motion(channel: str, host: Host) -> None:
    model = ConstantModel()
    with _emulator(channel, config=EmulatorConfig(), model=model):
        (msg,) = host.collect(rc.ID_MOTION_STATE, 1)
    assert rc.decode_frame(msg.arbitration_id, msg.data) == pytest.approx((0.1, 0.0, 0.0, 0.0))
    assert model.calls


def test_tcp_control_channel_sets_a_fault_and_reports_state(emulator: RangerEmulator) -> None:
    server, port = serve_tcp(emulator, 0, on_quit=lambda: None)
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT) as conn:
            requests = [
                json.dumps({"cmd": "fault", "name": "estop", "value": True}),
                '{"cmd": "state"}',
                "no",
            ]
            conn.sendall("".join(r + "\n" for r in requests).encode())
            with conn.makefile("r", encoding="utf-8") as reader:
                replies = [json.loads(reader.readline()) for _ in requests]
    finally:
        server.close()
    assert replies[0] == {"ok": True}
    assert replies[1]["state"]["vehicle_state"] == 1
    assert replies[2]["ok"] is False


def test_unknown_fault_name_is_refused(emulator: RangerEmulator) -> None:
    with pytest.raises(ValueError, match="unknown fault"):
        emulator.set_fault("flat_tyre", True)
