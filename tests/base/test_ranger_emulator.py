"""The emulator on its own, driven with raw frames: host-frame reactions, watchdog, schedule, model hook."""

from __future__ import annotations

import itertools
import json
import math
import socket
import time
from collections.abc import Callable, Iterator, Sequence

import can
import pytest

from agent.base import ranger_codec as rc
from firmware_shims.ranger.control import serve_tcp
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator
from firmware_shims.ranger.model import TRACK, WHEELBASE, AchievedMotion, CommandedMotion, KinematicModel
from tests.base.rig import wait_until

pytestmark = pytest.mark.unit

TIMEOUT = 30.0  # s for an awaited event: generous for a loaded machine, returns as soon as it happens
COMMAND_PERIOD = 0.02  # s: the ugv_sdk demo and the driver send their commands at 50 Hz
LSB = 1.5e-3  # rad: 0x221 and 0x271 carry mrad (the emulator rounds, the SDK truncates)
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

    def stream(
        self,
        frames: Sequence[rc.CanFrame],
        until: Callable[[list[rc.Feedback]], bool],
        what: str,
    ) -> list[rc.Feedback]:
        """Send `frames` every COMMAND_PERIOD and decode all feedback until `until(history)` holds."""
        history: list[rc.Feedback] = []
        deadline = time.monotonic() + TIMEOUT
        next_send = 0.0
        while True:
            now = time.monotonic()
            assert now < deadline, f"{what} did not happen within {TIMEOUT} s"
            if now >= next_send:
                for frame in frames:
                    self.send(frame)
                next_send = now + COMMAND_PERIOD
            msg = self.bus.recv(timeout=COMMAND_PERIOD)
            if msg is not None:
                history.append(rc.decode_frame(msg.arbitration_id, msg.data))
                if until(history):
                    return history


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


def _after(history: list[rc.Feedback], first: Callable[[rc.Feedback], bool]) -> list[rc.Feedback]:
    """What came after the first frame for which `first` holds (nothing if none did)."""
    for i, item in enumerate(history):
        if first(item):
            return history[i + 1 :]
    return []


def _steering_is(steering: float) -> Callable[[rc.Feedback], bool]:
    """A 0x221 reporting `steering`."""
    return lambda f: isinstance(f, rc.MotionState) and abs(f.steering - steering) < 1e-6


def _confirmed(mode: rc.MotionMode) -> Callable[[rc.Feedback], bool]:
    """A 0x291 reporting `mode`, no longer changing."""
    return lambda f: isinstance(f, rc.MotionModeState) and f == (mode, False)


def _angles(history: list[rc.Feedback]) -> list[tuple[float, float, float, float]]:
    return [f.angles for f in history if isinstance(f, rc.SteeringAngles)]


def _steer_actuators(history: list[rc.Feedback]) -> dict[int, rc.ActuatorHighSpeed]:
    """The first 0x255-0x258 frame of each steering motor (5..8) in `history`."""
    found: dict[int, rc.ActuatorHighSpeed] = {}
    for f in history:
        if isinstance(f, rc.ActuatorHighSpeed) and f.actuator >= 5:
            found.setdefault(f.actuator, f)
    return found


def _standing(history: list[rc.Feedback]) -> bool:
    """No wheel turned and the base reported no speed in any 0x281 / 0x221 of `history`."""
    speeds = [f.speeds for f in history if isinstance(f, rc.WheelSpeeds)]
    motion = [f for f in history if isinstance(f, rc.MotionState)]
    return bool(speeds) and all(v == (0.0,) * 4 for v in speeds) and all(m.linear == 0.0 for m in motion)


def _ackermann(inner: float) -> tuple[float, float, float, float]:
    """FL, FR, RL, RR for a left turn (spec §4): ICR at R from the centre, front and rear mirrored."""
    radius = (WHEELBASE / 2) / math.tan(inner) + TRACK / 2  # φi = atan((L/2)/(R − W/2))
    outer = math.atan((WHEELBASE / 2) / (radius + TRACK / 2))
    return (inner, outer, -inner, -outer)


_ACROSS = math.atan2(WHEELBASE, TRACK)  # a wheel perpendicular to the line from the centre to its corner
X_PATTERN = (-_ACROSS, _ACROSS, _ACROSS, -_ACROSS)  # spin (and park): FL, FR, RL, RR
# The ugv_sdk Ranger demo (spec §6): dual-Ackermann, speed 0, inner steering 0.4 rad.
DEMO = (rc.encode_motion_mode(rc.MotionMode.DUAL_ACKERMANN), rc.encode_motion_command(0.0, 0.0, 0.0, 0.4))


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


def test_after_a_stall_of_host_and_emulator_the_base_drove_no_longer_than_its_watchdog(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A loaded guest stalls the agent and the emulator together; the real base's firmware does not
    # stall, and stops 0.5 s after its last 0x111. Time here is a fake clock; no thread runs.
    now = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: now[0])
    emu = _emulator("never-opened")
    emu._last_step = now[0]

    def frame(f: rc.CanFrame) -> can.Message:
        return can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=False)

    emu._handle(frame(rc.encode_control_mode(rc.ControlMode.CAN)))
    for _ in range(100):  # 2 s at 0.2 m/s, refreshed every 20 ms: up to speed
        emu._handle(frame(rc.encode_motion_command(0.2, 0.0, 0.0, 0.0)))
        now[0] += 0.02
        emu._step(now[0])
    driven = emu.snapshot()["x"]
    now[0] += 2.0  # the stall; the first thing read after it is the host's next refresh
    emu._handle(frame(rc.encode_motion_command(0.2, 0.0, 0.0, 0.0)))
    emu._step(now[0])  # then the emulator's own tick
    through_stall = emu.snapshot()["x"] - driven
    # 0.5 s at 0.2 m/s, then the ramp down; the whole 2 s would be 0.4 m
    assert 0.08 <= through_stall <= 0.12, through_stall
    assert emu.stats.watchdog_expiries == 1


def test_the_loops_own_lateness_is_in_the_snapshot() -> None:
    # What a stale-state refusal on the agent's side is read against: no frame is fresher than the
    # emulator's tick that built it.
    emu = _emulator("never-opened")
    emu._count_tick_gap(0.02)
    emu._count_tick_gap(0.8)
    emu._count_tick_gap(0.1)
    stats = emu.snapshot()["stats"]
    assert (stats["max_tick_gap_s"], stats["late_ticks"]) == (0.8, 1)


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


def test_standing_base_turns_its_wheels_to_the_commanded_ackermann_angles(
    host: Host, emulator: RangerEmulator
) -> None:
    _enable(host, emulator)
    history = host.stream(DEMO, lambda h: bool(_angles(_after(h, _steering_is(0.4)))), "steering 0.4")
    assert _angles(_after(history, _steering_is(0.4)))[0] == pytest.approx(_ackermann(0.4), abs=LSB)
    assert _standing(history)


def test_steering_actuators_report_the_wheel_angles_as_positions(
    host: Host, emulator: RangerEmulator
) -> None:
    _enable(host, emulator)
    history = host.stream(
        DEMO, lambda h: len(_steer_actuators(_after(h, _steering_is(0.4)))) == 4, "steering 0.4"
    )
    actuators = _steer_actuators(_after(history, _steering_is(0.4)))
    positions = [actuators[n].position_pulses for n in (5, 6, 7, 8)]
    expected = [a / (2 * math.pi) * 4096 for a in _ackermann(0.4)]  # pulses on the steering axis
    assert positions == pytest.approx(expected, abs=1.5)
    assert [actuators[n].motor_speed_rpm for n in (5, 6, 7, 8)] == [0, 0, 0, 0]  # no longer turning


def test_standing_base_in_parallel_mode_turns_every_wheel_to_the_heading(
    host: Host, emulator: RangerEmulator
) -> None:
    _enable(host, emulator)
    crab = [rc.encode_motion_mode(rc.MotionMode.PARALLEL), rc.encode_motion_command(0.0, 0.0, 0.0, 1.0)]
    history = host.stream(crab, lambda h: bool(_angles(_after(h, _steering_is(1.0)))), "heading 1.0")
    assert _angles(_after(history, _steering_is(1.0)))[0] == pytest.approx((1.0,) * 4, abs=LSB)
    assert _standing(history)


def test_spin_mode_change_ends_with_the_wheels_across_their_corner_radii(
    host: Host, emulator: RangerEmulator
) -> None:
    _enable(host, emulator)
    spin = [rc.encode_motion_mode(rc.MotionMode.SPIN), rc.encode_motion_command(0.0, 0.0, 0.0, 0.0)]
    done = _confirmed(rc.MotionMode.SPIN)
    history = host.stream(spin, lambda h: bool(_angles(_after(h, done))), "spin mode")
    assert _angles(_after(history, done))[0] == pytest.approx(X_PATTERN, abs=LSB)


def test_wheels_turn_back_after_a_stop_without_rolling(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    mode = rc.encode_motion_mode(rc.MotionMode.PARALLEL)
    host.stream(
        [mode, rc.encode_motion_command(0.2, 0.0, 0.0, 1.5)],
        lambda h: isinstance(h[-1], rc.WheelSpeeds) and any(h[-1].speeds),
        "crabbing",
    )

    def still(f: rc.Feedback) -> bool:
        return isinstance(f, rc.MotionState) and f == (0.0, 0.0, 0.0, 0.0)  # not 0x311's four zeros

    history = host.stream(
        [mode, rc.encode_motion_command(0.0, 0.0, 0.0, 0.0)],
        lambda h: bool(_angles(_after(h, still))),
        "standstill at heading 0",
    )
    assert _angles(_after(history, still))[0] == pytest.approx((0.0,) * 4, abs=LSB)


def test_wheels_turn_at_the_steering_rate_not_in_one_step(channel: str, host: Host) -> None:
    rate = 0.25  # rad/s of the 0x221 steering: slow, so that many frames fall inside the turn
    with _emulator(channel, model=KinematicModel(steering_rate=rate)) as emu:
        _enable(host, emu)
        history = host.stream(DEMO, lambda h: bool(_after(h, _steering_is(0.4))), "steering 0.4")
    inner = [a[0] for a in _angles(history)]
    assert any(0.0 < a < 0.4 - LSB for a in inner)
    assert inner == sorted(inner)
    turning = [f.motor_speed_rpm for f in history if isinstance(f, rc.ActuatorHighSpeed) and f.actuator == 5]
    assert round(rate / (2 * math.pi) * 60.0) in turning


def test_wheels_leave_the_park_pattern_only_on_a_motion_command(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    park = rc.encode_motion_mode(rc.MotionMode.PARK)
    parked = _confirmed(rc.MotionMode.PARK)
    history = host.stream([park], lambda h: bool(_angles(_after(h, parked))), "park mode")
    assert _angles(_after(history, parked))[0] == pytest.approx(X_PATTERN, abs=LSB)
    # Spec §1.5: to release, mode 0 then a zero motion command; the mode change alone leaves the wheels.
    ackermann = rc.encode_motion_mode(rc.MotionMode.DUAL_ACKERMANN)
    released = _confirmed(rc.MotionMode.DUAL_ACKERMANN)
    history = host.stream([ackermann], lambda h: bool(_angles(_after(h, released))), "dual-Ackermann")
    assert _angles(_after(history, released))[0] == pytest.approx(X_PATTERN, abs=LSB)
    host.stream(
        [ackermann, rc.encode_motion_command(0.0, 0.0, 0.0, 0.0)],
        lambda h: bool(_angles(h)) and _angles(h)[-1] == (0.0,) * 4,
        "the wheels to re-centre",
    )


def test_estop_turns_the_wheels_to_the_park_pattern(host: Host, emulator: RangerEmulator) -> None:
    _enable(host, emulator)
    host.stream(DEMO, lambda h: any(a[0] > 0.3 for a in _angles(h)), "the wheels to steer")
    emulator.set_fault("estop", True)  # spec §1.5: firmware V5.9.1 notes say "E-stop parks the wheels"
    host.stream(
        DEMO,
        lambda h: bool(_angles(h)) and _angles(h)[-1] == pytest.approx(X_PATTERN, abs=LSB),
        "the park pattern",
    )
