"""The agent's xArm driver (`XArm`) on the unmodified SDK against the mock controller process."""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from agent.arm.interface import ArmLimits
from agent.arm.xarm import XArm, XArmConfig, XArmControllerError, XArmError
from agent.errors import DeviceConnectionError, DeviceError, SafetyTripError, StaleDataError
from agent.safety import SafetyMonitor
from agent.types import Twist3D
from firmware_shims.xarm.kinematics import XArm6Kinematics
from tests.arm.conftest import MockProcess, wait_for

pytestmark = pytest.mark.e2e

THRESHOLDS_A = (5.0,) * 6
# The longest hold the config allows (a second: issue 20's physical ranges), longer than the stops under
# test take (trip, report loss) on an idle machine, so they, not the firmware duration or the hold
# watchdog, end the motion. On a machine stalled past a second these tests can pass without telling
# the two apart; they cannot fail for it.
LONG_HOLD = ArmLimits(max_command_duration=1.0)


@pytest.fixture
def safety() -> SafetyMonitor:
    return SafetyMonitor(THRESHOLDS_A)


# Replies are awaited this long: a loaded machine answers a healthy call late (clean_warn took over
# 0.3 s at load 7). The tests of a reply that never comes or comes too late use `impatient_arm`.
PATIENT_S = 5.0
IMPATIENT_S = 1.0


def _config(mock: MockProcess, **kw: object) -> XArmConfig:
    return XArmConfig(ip=mock.ip, **{"command_timeout_s": PATIENT_S, **kw})  # type: ignore[arg-type]


@pytest.fixture
def arm(mock: MockProcess, safety: SafetyMonitor) -> Iterator[XArm]:
    with XArm(_config(mock), safety=safety) as arm:
        yield arm


@pytest.fixture
def impatient_arm(mock: MockProcess, safety: SafetyMonitor) -> Iterator[XArm]:
    """An arm that gives up on a reply after IMPATIENT_S: for the replies that are late or never come."""
    with XArm(_config(mock, command_timeout_s=IMPATIENT_S), safety=safety) as arm:
        yield arm


@pytest.fixture
def long_hold_arm(mock: MockProcess, safety: SafetyMonitor) -> Iterator[XArm]:
    with XArm(_config(mock, limits=LONG_HOLD), safety=safety) as arm:
        yield arm


def _stopped_after_moving(mock: MockProcess) -> bool:
    status = mock.status()
    return status["state"] == 2 and not status["moving"]  # state 1 while a velocity command runs


def test_open_enables_cartesian_velocity_mode_and_reports_currents(arm: XArm, mock: MockProcess) -> None:
    status = mock.status()
    assert (status["enabled"], status["mode"], status["state"], status["report_current"]) == (
        True,
        5,
        2,
        True,
    )
    assert arm.joint_currents(max_age_s=0.1).amps == pytest.approx(status["currents_a"], abs=0.05)


def test_open_fails_with_a_connection_error_when_nothing_listens(safety: SafetyMonitor) -> None:
    with pytest.raises(DeviceConnectionError, match=r"127\.0\.0\.250"):
        XArm(XArmConfig(ip="127.0.0.250"), safety=safety).open()


def test_twist_is_clamped_in_the_send_path_and_the_call_returns_what_was_sent(
    arm: XArm, mock: MockProcess
) -> None:
    sent = arm.set_ee_twist(Twist3D(vx=1.0), duration_s=0.05)
    assert sent == Twist3D(vx=ArmLimits().max_linear_speed)
    last = mock.status()["last_command"]
    assert last["speeds"][0] == pytest.approx(sent.vx * 1e3)  # m/s -> mm/s on the wire


def test_every_velocity_command_carries_the_firmware_duration(arm: XArm, mock: MockProcess) -> None:
    arm.set_ee_twist(Twist3D(vy=0.01), duration_s=5.0)  # clamped to max_command_duration
    assert mock.status()["last_command"]["duration_s"] == pytest.approx(ArmLimits().max_command_duration)


def test_commanded_twist_moves_the_pose_and_joints_consistently(arm: XArm, mock: MockProcess) -> None:
    start = arm.ee_pose()
    arm.set_ee_twist(Twist3D(vz=0.02), duration_s=0.5)
    assert wait_for(lambda: _stopped_after_moving(mock))  # the firmware duration ends the motion
    end = arm.ee_pose()
    assert end.z - start.z == pytest.approx(0.02 * 0.5, abs=2e-3)  # 10 mm, within a few 10 ms ticks
    assert (end.x, end.y) == pytest.approx((start.x, start.y), abs=5e-4)
    x, y, z, *_ = XArm6Kinematics().pose(np.array(arm.joint_angles()))
    assert (x, y, z) == pytest.approx((end.x, end.y, end.z), abs=1e-5)


def test_ee_pose_orientation_is_the_flange_pointing_down(arm: XArm) -> None:
    pose = arm.ee_pose()
    assert abs(pose.qx) == pytest.approx(1.0, abs=1e-4)  # roll pi about x


def test_hold_watchdog_zeroes_the_arm_when_commands_stop(arm: XArm, mock: MockProcess) -> None:
    arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.1)
    assert wait_for(lambda: mock.status()["last_command"]["speeds"] == [0.0] * 6)
    assert arm.counters["watchdog_stops"] >= 1


def test_currents_arrive_at_the_real_time_report_rate(arm: XArm, mock: MockProcess) -> None:
    # Counted against the mock's own frames, not wall time, so a slow machine slows both sides alike.
    reports, frames = arm.counters["reports"], mock.status()["counter"]
    assert wait_for(lambda: mock.status()["counter"] - frames >= 50)
    sent = mock.status()["counter"] - frames
    received = arm.counters["reports"] - reports
    assert received >= sent // 2  # the 5 Hz rich report would give one sample per 20 frames


def test_gripper_position_round_trips_through_the_sdk(arm: XArm) -> None:
    arm.set_gripper(0.5)
    assert wait_for(lambda: abs(arm.gripper_opening() - 0.5) < 0.01)


def test_current_spike_trips_the_monitor_and_the_mock_sees_zero_velocity(
    long_hold_arm: XArm, mock: MockProcess, safety: SafetyMonitor
) -> None:
    long_hold_arm.set_ee_twist(Twist3D(vx=0.02), duration_s=LONG_HOLD.max_command_duration)
    assert wait_for(lambda: mock.status()["moving"])
    base_stops: list[int] = []
    safety.add_stop_hook(lambda: base_stops.append(1))
    mock.control.call("spike", joint=2, amps=20.0, duration_s=0.2)
    assert wait_for(lambda: safety.tripped)
    assert safety.event is not None
    assert safety.event.joint == 2
    assert wait_for(lambda: base_stops == [1], timeout_s=1.0)  # hooks run just after the latch
    assert wait_for(lambda: not mock.status()["moving"], timeout_s=2.0)
    assert mock.status()["last_command"]["speeds"] == [0.0] * 6


def test_a_trip_stays_latched_and_refuses_motion(arm: XArm, mock: MockProcess, safety: SafetyMonitor) -> None:
    mock.control.call("spike", joint=1, amps=20.0, duration_s=0.05)
    assert wait_for(lambda: safety.tripped)
    # The spike is over (the arm has a sample under every threshold again); the latch is not.
    assert wait_for(lambda: max(map(abs, arm.joint_currents().amps)) < min(THRESHOLDS_A))
    with pytest.raises(SafetyTripError):
        arm.set_ee_twist(Twist3D(vx=0.01))


def test_controller_error_is_decoded_latched_and_stops_everything(
    arm: XArm, mock: MockProcess, safety: SafetyMonitor
) -> None:
    mock.control.call("inject_error", code=31)
    assert wait_for(lambda: arm.fault is not None)
    assert arm.fault is not None
    assert arm.fault.controller_code == 31
    assert "Collision" in arm.fault.words
    assert safety.event is not None
    assert "31" in safety.event.reason
    safety.reset()
    with pytest.raises(XArmControllerError, match="31"):
        arm.set_ee_twist(Twist3D(vx=0.01))


def test_recover_clears_the_error_and_keeps_the_configured_collision_sensitivity(
    mock: MockProcess, safety: SafetyMonitor
) -> None:
    with XArm(_config(mock, collision_sensitivity=5), safety=safety) as arm:
        mock.control.call("inject_error", code=31)
        assert wait_for(lambda: arm.fault is not None)
        arm.recover()
        safety.reset()
        assert arm.fault is None
        assert mock.status()["collision_sensitivity"] == 5
        assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_tool_frame_twist_is_rotated_by_the_flange_orientation(arm: XArm, mock: MockProcess) -> None:
    start = arm.ee_pose()
    arm.set_ee_twist(Twist3D(vz=0.02), frame="tool", duration_s=0.25)
    assert wait_for(lambda: _stopped_after_moving(mock))
    end = arm.ee_pose()
    assert start.z - end.z == pytest.approx(
        0.02 * 0.25, abs=2e-3
    )  # the flange points down: tool +z is base -z


def test_recover_raises_while_the_controller_error_persists(impatient_arm: XArm, mock: MockProcess) -> None:
    mock.control.call("inject_error", code=31)
    assert wait_for(lambda: impatient_arm.fault is not None)
    mock.control.call("malform_replies", kind="no_reply", register=16)  # clean_error never answers
    with pytest.raises(XArmError):
        impatient_arm.recover()
    assert impatient_arm.fault is not None


def test_warning_does_not_block_motion(arm: XArm, mock: MockProcess) -> None:
    mock.control.call("inject_warn", code=11)
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_report_loss_stops_the_arm_and_refuses_motion(long_hold_arm: XArm, mock: MockProcess) -> None:
    long_hold_arm.set_ee_twist(Twist3D(vx=0.02), duration_s=LONG_HOLD.max_command_duration)
    assert wait_for(lambda: mock.status()["moving"])
    mock.control.call("drop_report", refuse_s=1.0)
    assert wait_for(lambda: not long_hold_arm.reports_ok)
    assert mock.status()["last_command"]["speeds"] == [0.0] * 6  # sent before reports_ok turns False
    assert wait_for(lambda: not mock.status()["moving"], timeout_s=1.0)
    with pytest.raises(StaleDataError):
        long_hold_arm.set_ee_twist(Twist3D(vx=0.01))


@pytest.mark.slow
def test_motion_resumes_once_the_report_returns(arm: XArm, mock: MockProcess) -> None:
    mock.control.call("drop_report", refuse_s=0.2)
    assert wait_for(lambda: not arm.reports_ok, timeout_s=1.0)
    # Past `report_link_timeout_s` (1 s) the driver reconnects itself; the SDK alone would wait 2 s.
    assert wait_for(lambda: arm.link_up and arm.reports_ok, timeout_s=6.0)
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


class _LostRaceQueue(queue.Queue[bytes]):
    """The report queue as SDK 1.18.4's receiver sees it when it loses the race in its frame drop.

    The receiver checks `qsize() > 1`, then calls `get()` with no timeout; when the SDK's reader took
    the items in between, that `get()` blocks for ever (only the receiver itself puts). Here the check
    always passes and the reader always wins, so the receiver blocks on its next frame.
    """

    def qsize(self) -> int:
        return 2

    def get(self, block: bool = True, timeout: float | None = None) -> bytes:
        if block and timeout is None:  # the receiver's call; the reader always passes a timeout
            with self.mutex:
                self.queue.clear()
        return super().get(block, timeout)


def test_the_sdk_report_receiver_cannot_block_on_its_empty_queue(arm: XArm) -> None:
    # White box: the class of SDK 1.18.4's report queue, as the driver's containment leaves it. The
    # receiver itself is the only producer, so its drop `get()` on an empty queue must return.
    empty = type(arm._api._arm._stream_report.rx_que)()
    returned = threading.Event()

    def drop_like_the_receiver() -> None:
        empty.get()  # the receiver's `if qsize() > 1: get()` after the reader won the race: no timeout
        returned.set()

    threading.Thread(target=drop_like_the_receiver, name="owmm-test-receiver", daemon=True).start()
    assert returned.wait(2.0)
    assert arm.reports_ok


@pytest.fixture
def quick_link_arm(mock: MockProcess, safety: SafetyMonitor) -> Iterator[XArm]:
    config = _config(mock, limits=LONG_HOLD, report_link_timeout_s=0.5, reconnect_initial_s=0.1)
    with XArm(config, safety=safety) as arm:
        yield arm


def test_a_report_receiver_blocked_in_the_sdk_stops_the_arm_and_a_fresh_sdk_resumes(
    quick_link_arm: XArm, mock: MockProcess
) -> None:
    arm = quick_link_arm
    arm.set_ee_twist(Twist3D(vx=0.02), duration_s=LONG_HOLD.max_command_duration)
    assert wait_for(lambda: mock.status()["moving"])
    report_port = arm._api._arm._stream_report  # white box: the SDK's report socket thread
    blocked = _LostRaceQueue()
    report_port.rx_que = report_port.rx_parse.rx_que = blocked
    assert wait_for(lambda: not arm.reports_ok)
    assert wait_for(lambda: not mock.status()["moving"], timeout_s=1.0)
    assert wait_for(lambda: arm.counters["report_link_failures"] == 1, timeout_s=3.0)
    assert wait_for(lambda: arm.link_up and arm.reports_ok, timeout_s=10.0)
    assert (arm.counters["reconnects"], arm.counters["abandoned_sdk"]) == (1, 0)  # the receiver was woken
    assert not report_port.is_alive()
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_reports_stalled_on_an_open_socket_stop_the_arm_until_a_fresh_sdk_gets_them(
    quick_link_arm: XArm, mock: MockProcess
) -> None:
    arm = quick_link_arm
    arm.set_ee_twist(Twist3D(vx=0.02), duration_s=LONG_HOLD.max_command_duration)
    assert wait_for(lambda: mock.status()["moving"])
    mock.control.call("stall_reports", seconds=2.0)
    assert wait_for(lambda: not arm.reports_ok)
    assert mock.status()["last_command"]["speeds"] == [0.0] * 6
    assert wait_for(lambda: not mock.status()["moving"], timeout_s=1.0)
    assert wait_for(lambda: arm.counters["report_link_failures"] == 1, timeout_s=3.0)
    with pytest.raises(DeviceError):
        arm.set_ee_twist(Twist3D(vx=0.01))
    assert wait_for(lambda: arm.link_up and arm.reports_ok, timeout_s=10.0)
    assert arm.counters["reconnects"] >= 1
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_close_during_a_report_stall_returns_promptly(mock: MockProcess, safety: SafetyMonitor) -> None:
    config = _config(mock, report_link_timeout_s=0.2, connect_report_timeout_s=30.0, close_timeout_s=5.0)
    arm = XArm(config, safety=safety).open()
    mock.control.call("stall_reports", seconds=30.0)
    assert wait_for(lambda: arm.counters["report_link_failures"] == 1, timeout_s=3.0)
    closer = threading.Thread(target=arm.close, name="owmm-test-close", daemon=True)
    closer.start()
    closer.join(10.0)  # far below the 30 s first-report wait of the reconnect under way
    assert not closer.is_alive()


def test_command_socket_loss_reconnects_with_backoff(impatient_arm: XArm, mock: MockProcess) -> None:
    impatient_arm.set_ee_twist(Twist3D(vx=0.02), duration_s=0.3)
    mock.control.call("drop_command", refuse_s=0.3)
    # The waits are hang guards: the loss is seen after a reply timeout (IMPATIENT_S), then a backoff.
    assert wait_for(lambda: not impatient_arm.link_up, timeout_s=10.0)
    with pytest.raises(DeviceConnectionError):
        impatient_arm.set_ee_twist(Twist3D(vx=0.01))
    assert wait_for(lambda: impatient_arm.link_up and impatient_arm.reports_ok, timeout_s=30.0)
    assert impatient_arm.counters["reconnects"] == 1
    assert impatient_arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)
    assert mock.status()["mode"] == 5


@pytest.mark.parametrize("kind", ["short_payload", "wrong_register", "invalid", "garbage", "no_reply"])
def test_malformed_replies_raise_typed_errors_and_the_driver_keeps_working(
    impatient_arm: XArm, mock: MockProcess, kind: str
) -> None:
    mock.control.call("malform_replies", kind=kind, register=41)
    with pytest.raises(DeviceError):
        impatient_arm.ee_pose()
    pose = impatient_arm.ee_pose()
    assert math.isfinite(pose.x)


def test_a_truncated_reply_does_not_crash_the_driver(impatient_arm: XArm, mock: MockProcess) -> None:
    mock.control.call("malform_replies", kind="truncated", register=41)
    with pytest.raises(DeviceError):
        impatient_arm.ee_pose()
    # The truncated frame swallows the start of the next reply; only a fresh socket resynchronises,
    # after 4 bad replies of up to IMPATIENT_S each and a reconnect (a hang guard, not a speed bound).
    assert wait_for(lambda: _pose_ok(impatient_arm), timeout_s=30.0)
    assert impatient_arm.counters["reconnects"] == 1


def _pose_ok(arm: XArm) -> bool:
    try:
        arm.ee_pose()
    except DeviceError:
        return False
    return True


@pytest.mark.parametrize("kind", ["bad_size", "truncated"])
def test_malformed_report_frames_cost_a_reconnect_not_a_crash(
    arm: XArm, mock: MockProcess, kind: str
) -> None:
    mock.control.call("malform_reports", kind=kind, count=1)
    assert wait_for(lambda: not arm.reports_ok, timeout_s=1.0)
    assert arm.is_open
    assert wait_for(lambda: arm.link_up and arm.reports_ok, timeout_s=6.0)
    assert math.isfinite(arm.ee_pose().x)


def test_an_unexpected_error_in_the_watchdog_stops_the_arm_and_the_watchdog_goes_on(
    long_hold_arm: XArm, mock: MockProcess, monkeypatch: pytest.MonkeyPatch
) -> None:
    arm = long_hold_arm
    arm.set_ee_twist(Twist3D(vx=0.02), duration_s=5.0)
    assert wait_for(lambda: mock.status()["moving"], timeout_s=2.0)
    real_check_link = arm._check_link
    failures = iter([RuntimeError("a bug in the watchdog")])

    def check_link_failing_once(api: object, now_ns: int) -> None:
        error = next(failures, None)
        if error is not None:
            raise error
        real_check_link(api, now_ns)

    monkeypatch.setattr(arm, "_check_link", check_link_failing_once)
    assert wait_for(lambda: arm.counters["watchdog_errors"] == 1, timeout_s=2.0)
    assert wait_for(lambda: not mock.status()["moving"], timeout_s=2.0)  # stopped, not left to the hold
    assert wait_for(lambda: arm.link_up and arm.reports_ok, timeout_s=6.0)  # the watchdog reconnected
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_a_stop_does_not_wait_for_a_slow_call_holding_the_send_lock(
    long_hold_arm: XArm, mock: MockProcess
) -> None:
    arm = long_hold_arm
    arm.set_ee_twist(Twist3D(vx=0.02), duration_s=5.0)
    assert wait_for(lambda: mock.status()["moving"], timeout_s=2.0)
    held, release = threading.Event(), threading.Event()

    def slow_call() -> None:  # a controller reply that takes its full command timeout
        with arm._send_lock:
            held.set()
            release.wait(10.0)

    caller = threading.Thread(target=slow_call, name="owmm-test-slow-call", daemon=True)
    caller.start()
    try:
        assert held.wait(2.0)
        stopper = threading.Thread(target=arm.stop, name="owmm-test-stop", daemon=True)
        stopper.start()
        stopper.join(2.0)
        assert not stopper.is_alive()  # it did not wait for the slow call to end
        assert arm.counters["unlocked_stops"] == 1
        assert wait_for(lambda: not mock.status()["moving"], timeout_s=2.0)
    finally:
        release.set()
        caller.join(5.0)


def test_close_joins_the_watchdog_thread(mock: MockProcess, safety: SafetyMonitor) -> None:
    arm = XArm(_config(mock), safety=safety).open()
    assert "owmm-xarm-watchdog" in {t.name for t in threading.enumerate()}
    arm.close()
    assert "owmm-xarm-watchdog" not in {t.name for t in threading.enumerate()}


def test_an_error_present_at_connect_opens_faulted_and_recover_clears_it(
    mock: MockProcess, safety: SafetyMonitor
) -> None:
    mock.control.call("inject_error", code=31)
    with XArm(_config(mock), safety=safety) as arm:
        assert arm.fault is not None
        arm.recover()
        safety.reset()
        assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05) == Twist3D(vx=0.01)


def test_delayed_replies_within_the_timeout_still_succeed(arm: XArm, mock: MockProcess) -> None:
    mock.control.call("delay_replies", ms=50)
    start = time.monotonic()
    assert arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.2) == Twist3D(vx=0.01)
    assert time.monotonic() - start >= 0.05
    mock.control.call("delay_replies", ms=0)


def test_replies_slower_than_the_timeout_raise_a_timeout_error(
    impatient_arm: XArm, mock: MockProcess
) -> None:
    mock.control.call("delay_replies", ms=2500)  # well past IMPATIENT_S
    with pytest.raises(XArmError, match="timeout"):
        impatient_arm.ee_pose()
    mock.control.call("delay_replies", ms=0)


def test_a_non_finite_twist_is_refused_before_the_wire(arm: XArm, mock: MockProcess) -> None:
    before = mock.status()["last_command"]
    with pytest.raises(ValueError, match="non-finite"):
        arm.set_ee_twist(Twist3D(vx=math.nan))
    assert mock.status()["last_command"] == before


def test_owmm_arm_status_prints_the_arm_state(mock: MockProcess, capsys: pytest.CaptureFixture[str]) -> None:
    from agent.cli import main

    assert main(["arm", "status", "--ip", mock.ip]) == 0
    out = capsys.readouterr().out
    assert "link up, reports ok" in out
    assert "thresholds" in out
