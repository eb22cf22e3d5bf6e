"""Driver logic with a fake SDK object (no sockets): ordering of a trip's stop against concurrent sends."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import pytest

from agent.arm.xarm import XArm, XArmConfig
from agent.errors import DeviceConnectionError, SafetyTripError
from agent.safety import SafetyEvent, SafetyMonitor
from agent.types import Twist3D
from tests.arm.conftest import wait_for
from tests.arm.fake_sdk import BlockingDisconnectXArmAPI, FakeXArmAPI

pytestmark = pytest.mark.unit


class _SignallingMonitor(SafetyMonitor):
    """Signals each read of the latch, i.e. when a send path has passed the base class's unlocked check."""

    def __init__(self) -> None:
        super().__init__([5.0] * 6)
        self.latch_read = threading.Event()

    @property
    def tripped(self) -> bool:
        tripped = super().tripped
        self.latch_read.set()
        return tripped


@pytest.fixture
def fake_arm() -> Iterator[tuple[XArm, FakeXArmAPI, SafetyMonitor]]:
    made: list[FakeXArmAPI] = []

    def factory(ip: str, **kw: object) -> FakeXArmAPI:
        made.append(FakeXArmAPI(ip, **kw))
        return made[-1]

    safety = _SignallingMonitor()
    # The fake reports on demand only: long report bounds (report_timeout_s at its 2 s ceiling), so that
    # no test here sees a report loss.
    config = XArmConfig(ip="127.0.0.1", gripper=False, report_timeout_s=2.0, report_link_timeout_s=5.0)
    arm = XArm(config, safety=safety, api_factory=factory).open()
    yield arm, made[0], safety
    arm.close()


def test_no_nonzero_command_follows_the_zero_sent_by_a_trip(
    fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor],
) -> None:
    arm, api, safety = fake_arm
    sent = threading.Event()
    give_up = threading.Event()  # a loop the trip never ends must not outlive the test
    marks: list[int] = []  # commands recorded when the trip's stops are done (the arm's hook runs first)
    safety.add_stop_hook(lambda: marks.append(len(api.velocity_calls)))

    def command_loop() -> None:
        while not give_up.is_set():
            try:
                arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)
            except SafetyTripError:
                return
            sent.set()

    loop = threading.Thread(target=command_loop, name="owmm-test-commands", daemon=True)
    loop.start()
    try:
        assert sent.wait(2.0)
        for _ in range(50):  # normal reports while commands stream
            api.push_report([0.1] * 6)
        api.push_report([0.1, 9.0, 0.1, 0.1, 0.1, 0.1])  # the report thread trips the monitor
        loop.join(2.0)
        assert not loop.is_alive()
    finally:
        give_up.set()
    assert safety.event is not None
    calls = api.velocity_calls
    trip_zero = marks[0] - 1  # the trip's zero, or a zero sent after it
    assert any(any(c) for c in calls[:trip_zero]), "no commands streamed before the trip"
    assert all(not any(c) for c in calls[trip_zero:]), calls[trip_zero:]


def test_a_trip_after_the_latch_check_but_before_the_send_lock_still_refuses_the_command(
    fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor],
) -> None:
    arm, api, safety = fake_arm
    assert isinstance(safety, _SignallingMonitor)
    refused = threading.Event()

    def command() -> None:
        try:
            arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)
        except SafetyTripError:
            refused.set()

    thread = threading.Thread(target=command, name="owmm-test-command", daemon=True)
    with arm._send_lock:  # white box: hold the command back between its latch check and the wire
        safety.latch_read.clear()
        thread.start()
        assert safety.latch_read.wait(2.0)
        safety.trip(SafetyEvent(1, "test trip"))  # the trip's zero goes out while the command waits
    thread.join(2.0)
    assert refused.is_set()
    assert not any(api.velocity_calls[-1])


def test_twist_goes_to_the_sdk_in_mm_s_and_rad_s(fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor]) -> None:
    arm, api, _ = fake_arm
    arm.set_ee_twist(Twist3D(vx=0.01, wz=0.2), duration_s=0.1)
    assert api.velocity_calls[-1] == pytest.approx([10.0, 0.0, 0.0, 0.0, 0.0, 0.2])


def test_a_zero_duration_sends_a_stop(fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor]) -> None:
    arm, api, _ = fake_arm
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.0) == Twist3D()
    assert api.velocity_calls[-1] == [0.0] * 6


def test_a_nan_duration_is_refused_before_the_wire(fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor]) -> None:
    # min/max cannot bound NaN, and the firmware reads a NaN duration as "hold until the next command".
    arm, api, _ = fake_arm
    before = len(api.velocity_calls)
    with pytest.raises(ValueError, match="NaN"):
        arm.set_ee_twist(Twist3D(vx=0.01), duration_s=math.nan)
    assert len(api.velocity_calls) == before


def test_a_non_finite_current_sample_is_dropped_not_taken_as_fresh(
    fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor],
) -> None:
    arm, api, safety = fake_arm
    before = arm.joint_currents()
    api.push_report([0.1, math.nan, 0.1, 0.1, 0.1, 0.1])
    assert (arm.joint_currents(), arm.counters["malformed"], safety.tripped) == (before, 1, False)


# ---------------------------------------------------------------- an SDK whose report thread blocks
# What SDK 1.18.4 did under load: its report receiver blocked for ever, so reports stopped on an open
# socket, and its `disconnect()` (which joins that receiver) never returned.
QUICK_LINK = {
    "report_timeout_s": 0.05,
    "report_link_timeout_s": 0.2,
    "sdk_disconnect_timeout_s": 0.2,
    "close_timeout_s": 2.0,
    "reconnect_initial_s": 0.05,
    "reconnect_max_s": 0.1,
    "connect_report_timeout_s": 0.5,
}


@pytest.fixture
def blocking_sdk() -> Iterator[tuple[XArm, list[BlockingDisconnectXArmAPI]]]:
    made: list[BlockingDisconnectXArmAPI] = []

    def factory(ip: str, **kw: object) -> BlockingDisconnectXArmAPI:
        made.append(BlockingDisconnectXArmAPI(ip, **kw))
        return made[-1]

    config = XArmConfig(ip="127.0.0.1", gripper=False, **QUICK_LINK)  # type: ignore[arg-type]
    arm = XArm(config, safety=SafetyMonitor([5.0] * 6), api_factory=factory).open()
    yield arm, made
    for api in made:
        api.release.set()  # lets the abandoned disconnect helpers end before the thread-leak check
    arm.close()


def _close_within(arm: XArm, bound_s: float) -> bool:
    closer = threading.Thread(target=arm.close, name="owmm-test-close", daemon=True)
    closer.start()
    closer.join(bound_s)
    return not closer.is_alive()


def test_reports_gone_past_the_link_bound_stop_the_arm_first(
    blocking_sdk: tuple[XArm, list[BlockingDisconnectXArmAPI]],
) -> None:
    arm, made = blocking_sdk
    arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.5)  # no report follows the first one
    assert wait_for(lambda: arm.counters["report_link_failures"] == 1)
    assert made[0].velocity_calls[-1] == [0.0] * 6
    assert any(made[0].velocity_calls[0])


def test_a_blocked_sdk_is_dropped_and_a_fresh_instance_connected(
    blocking_sdk: tuple[XArm, list[BlockingDisconnectXArmAPI]],
) -> None:
    arm, made = blocking_sdk
    # Each fresh fake reports once at registration, then goes silent: every instance is dropped in turn.
    assert wait_for(lambda: arm.counters["reconnects"] >= 1 and len(made) >= 2)
    assert made[0].disconnect_called.is_set()
    assert arm.counters["abandoned_sdk"] >= 1  # its disconnect() never returned; the driver went on


def test_reports_of_a_dropped_sdk_instance_are_ignored(
    blocking_sdk: tuple[XArm, list[BlockingDisconnectXArmAPI]],
) -> None:
    arm, made = blocking_sdk
    assert wait_for(lambda: len(made) >= 2)
    before = arm.counters["reports"]
    made[0].push_report([0.1] * 6)  # its report thread is still running
    assert arm.counters["reports"] == before


def test_close_returns_although_the_sdk_disconnect_blocks(
    blocking_sdk: tuple[XArm, list[BlockingDisconnectXArmAPI]],
) -> None:
    arm, made = blocking_sdk
    assert _close_within(arm, bound_s=5.0)
    assert not arm.is_open
    assert all(api.disconnect_called.is_set() for api in made)


def test_a_controller_that_never_answers_fails_the_open_and_its_late_sdk_is_disconnected() -> None:
    answer = threading.Event()
    made: list[FakeXArmAPI] = []

    def factory(ip: str, **kw: object) -> FakeXArmAPI:
        answer.wait(10.0)  # the SDK in its get_version retries
        made.append(FakeXArmAPI(ip, **kw))
        return made[-1]

    config = XArmConfig(ip="127.0.0.1", gripper=False, connect_timeout_s=0.2)
    arm = XArm(config, safety=SafetyMonitor([5.0] * 6), api_factory=factory)
    with pytest.raises(DeviceConnectionError, match="no connection within"):
        arm.open()
    answer.set()
    assert wait_for(lambda: bool(made) and not made[0].connected)
