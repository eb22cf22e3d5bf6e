"""Driver logic with a fake SDK object (no sockets): ordering of a trip's stop against concurrent sends."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from agent.arm.xarm import XArm, XArmConfig
from agent.errors import SafetyTripError
from agent.safety import SafetyMonitor
from agent.types import Twist3D
from tests.arm.fake_sdk import FakeXArmAPI

pytestmark = pytest.mark.unit


@pytest.fixture
def fake_arm() -> Iterator[tuple[XArm, FakeXArmAPI, SafetyMonitor]]:
    made: list[FakeXArmAPI] = []

    def factory(ip: str, **kw: object) -> FakeXArmAPI:
        made.append(FakeXArmAPI(ip, **kw))
        return made[-1]

    safety = SafetyMonitor([5.0] * 6)
    config = XArmConfig(ip="127.0.0.1", gripper=False, report_timeout_s=5.0)  # the fake reports on demand
    arm = XArm(config, safety=safety, api_factory=factory).open()
    yield arm, made[0], safety
    arm.close()


def test_no_nonzero_command_follows_the_zero_sent_by_a_trip(
    fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor],
) -> None:
    arm, api, safety = fake_arm
    sent = threading.Event()

    def command_loop() -> None:
        while True:
            try:
                arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)
            except SafetyTripError:
                return
            sent.set()

    loop = threading.Thread(target=command_loop, name="owmm-test-commands")
    loop.start()
    assert sent.wait(2.0)
    for _ in range(50):  # normal reports while commands stream
        api.push_report([0.1] * 6)
    api.push_report([0.1, 9.0, 0.1, 0.1, 0.1, 0.1])  # the report thread trips the monitor
    loop.join(2.0)
    assert not loop.is_alive()
    assert safety.event is not None
    calls = api.velocity_calls
    first_zero = next(i for i, c in enumerate(calls) if not any(c) and i > 0)
    assert all(not any(c) for c in calls[first_zero:])


def test_twist_goes_to_the_sdk_in_mm_s_and_rad_s(fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor]) -> None:
    arm, api, _ = fake_arm
    arm.set_ee_twist(Twist3D(vx=0.01, wz=0.2), duration_s=0.1)
    assert api.velocity_calls[-1] == pytest.approx([10.0, 0.0, 0.0, 0.0, 0.0, 0.2])


def test_a_zero_duration_sends_a_stop(fake_arm: tuple[XArm, FakeXArmAPI, SafetyMonitor]) -> None:
    arm, api, _ = fake_arm
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.0) == Twist3D()
    assert api.velocity_calls[-1] == [0.0] * 6
