"""The safety latch stops every registered device once and refuses motion until reset."""

from __future__ import annotations

import pytest

from agent.clock import ManualClock
from agent.errors import SafetyTripError
from agent.safety import JointCurrents, SafetyMonitor

pytestmark = pytest.mark.unit


def test_first_sample_over_threshold_trips_and_stops_every_device() -> None:
    monitor = SafetyMonitor([2.0, 2.0, 2.0])
    stopped: list[str] = []
    monitor.add_stop_hook(lambda: stopped.append("arm"))
    monitor.add_stop_hook(lambda: stopped.append("base"))
    assert monitor.check(JointCurrents(1, (1.0, -1.9, 0.0))) is None
    event = monitor.check(JointCurrents(2, (1.0, -2.5, 0.0)))
    assert event is not None
    assert (event.joint, event.value_a, event.threshold_a) == (1, -2.5, 2.0)
    assert stopped == ["arm", "base"]
    monitor.check(JointCurrents(3, (9.0, 9.0, 9.0)))
    assert stopped == ["arm", "base"], "a latched monitor stops devices once per trip"


def test_latched_trip_refuses_motion_until_reset() -> None:
    monitor = SafetyMonitor([1.0])
    monitor.check(JointCurrents(1, (5.0,)))
    with pytest.raises(SafetyTripError, match="joint current over threshold"):
        monitor.require_clear()
    monitor.reset()
    monitor.require_clear()
    assert not monitor.tripped


def test_failing_stop_hook_does_not_keep_others_moving() -> None:
    monitor = SafetyMonitor([1.0])
    stopped: list[str] = []

    def broken() -> None:
        raise OSError("link down")

    monitor.add_stop_hook(broken)
    monitor.add_stop_hook(lambda: stopped.append("base"))
    monitor.check(JointCurrents(1, (5.0,)))
    assert stopped == ["base"]


def test_thresholds_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        SafetyMonitor([1.0, 0.0])


def test_manual_clock_advances_only_when_told() -> None:
    clock = ManualClock()
    clock.sleep(0.25)
    assert clock.now_ns() == 250_000_000
    with pytest.raises(ValueError, match="backwards"):
        clock.advance(-1.0)
