"""The whole hardware robot against both firmware shims over the real protocols (vcan0 CAN, loopback TCP).

Runs in a guest kernel through `tests/vcan/run.py tests/e2e` where the host has no CAN. Commands are
refreshed at 10 Hz (well inside the base's 0.5 s hold time and the arm's command duration); every wait
is generous.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import numpy as np
import pytest

from agent.base.ranger_driver import RangerBase
from agent.errors import SafetyTripError
from agent.robot import Robot
from agent.types import BodyTwist, Twist3D
from firmware_shims.ranger.wire import HostMotion, read_motion_command
from firmware_shims.xarm.process import MockProcess
from tests.e2e.shims import RangerEmulatorProcess, close_within, wait_until

# A hang must end in a traceback long before the vcan runner's own per-test limit.
pytestmark = [pytest.mark.vcan, pytest.mark.e2e, pytest.mark.timeout(240)]

REFRESH_S = 0.1
WAIT_S = 120.0  # only so that a hang fails the test; every wait returns once its event is seen
BASE_SPEED = 0.2  # m/s
ARM_SPEED = 0.04  # m/s
SPIKE_A = 6.0  # over every joint's threshold in current_thresholds.toml
SPIKE_S = 0.5  # five report periods of 0.1 s at the least, even on a slow UML


def _drive(
    robot: Robot, seconds: float, *, base: BodyTwist | None = None, arm: Twist3D | None = None
) -> None:
    """Refresh the commands every `REFRESH_S` for `seconds` (of the robot's clock)."""
    end_ns = robot.clock.now_ns() + round(seconds * 1e9)
    while robot.clock.now_ns() < end_ns:
        if base is not None:
            robot.base.set_twist(base)
        if arm is not None:
            robot.arm.set_ee_twist(arm, duration_s=3 * REFRESH_S)
        robot.clock.sleep(REFRESH_S)


def _drive_until(
    robot: Robot, condition: object, what: str, *, base: BodyTwist | None = None, arm: Twist3D | None = None
) -> None:
    assert callable(condition)
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {WAIT_S} s waiting for {what}")
        _drive(robot, REFRESH_S, base=base, arm=arm)


def _base_still(ranger: RangerEmulatorProcess) -> bool:
    state = ranger.snapshot()
    return bool(abs(state["vx"]) < 1e-3 and abs(state["vy"]) < 1e-3 and abs(state["wz"]) < 1e-3)


def _arm_still(xarm: MockProcess) -> bool:
    return not xarm.status()["moving"]


class MotionRecorder:
    """Every 0x111 motion command on the bus, with the kernel's receive stamp (wall clock, `time.time()`),
    from a listener of our own. The kernel's stamp, not the time this thread read it: on a loaded guest
    the listener reads a backlog late, and frames sent before a stop would look sent after it."""

    def __init__(self, channel: str) -> None:
        self._bus = can.Bus(
            interface="socketcan", channel=channel, can_filters=[{"can_id": 0x111, "can_mask": 0x7FF}]
        )
        self.frames: list[tuple[float, HostMotion]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, name="e2e-can-listener", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.2)
            if msg is not None and msg.arbitration_id == 0x111:
                with self._lock:
                    self.frames.append((msg.timestamp, read_motion_command(bytes(msg.data))))

    def since(self, t: float) -> list[HostMotion]:
        with self._lock:
            return [m for stamp, m in self.frames if stamp >= t]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(WAIT_S)  # it polls every 0.2 s
        self._bus.shutdown()
        assert not self._thread.is_alive(), "the CAN listener did not stop"


@pytest.fixture
def motion_frames(ranger: RangerEmulatorProcess) -> Iterator[MotionRecorder]:
    recorder = MotionRecorder(ranger.channel)
    yield recorder
    recorder.close()


def _is_zero(m: HostMotion) -> bool:
    return m.linear == 0.0 and m.angular == 0.0 and m.lateral == 0.0


# --- each device over its protocol -----------------------------------------------------------------


def test_base_drive_is_read_back_from_wheel_odometry(robot: Robot, ranger: RangerEmulatorProcess) -> None:
    _drive(robot, 2.0, base=BodyTwist(BASE_SPEED, 0.0, 0.0))
    robot.base.stop()
    wait_until(lambda: _base_still(ranger), WAIT_S, "the emulated base to stop")
    truth = ranger.snapshot()
    assert isinstance(robot.base, RangerBase)
    # The driver has read the base to its end once it holds a standstill 0x221 and a 0x311 after it
    # (frames come in order; the odometers close the last window of odometer_check).
    still = robot.base.wait_for(
        lambda s: s.motion is not None and s.motion.value[:3] == (0.0, 0.0, 0.0), WAIT_S, "0x221 standstill"
    ).motion
    assert still is not None
    robot.base.wait_for(
        lambda s: s.odometers is not None and s.odometers.stamp_ns > still.stamp_ns, WAIT_S, "0x311 after it"
    )
    odometry = robot.base.wheel_odometry(max_age_s=2.0)
    odometer = robot.base.odometer(max_age_s=2.0)
    assert truth["x"] > 0.15  # it really drove (0.2 m/s for 2 s, less the ramps and the mode switch)
    seen = f"0x311 odometer {odometer}, truth {truth}, driver {robot.base.state().stats}"
    assert odometry.pose.x == pytest.approx(truth["x"], abs=0.01, rel=0.03), seen
    assert abs(odometry.pose.y) < 0.02


def test_arm_ee_twist_is_read_back_as_pose(robot: Robot, xarm: MockProcess) -> None:
    before = robot.arm.ee_pose()
    started = time.monotonic()
    # Until the mock's own pose has moved 1 cm: how long that takes depends on how many refreshes a
    # loaded machine made in time (each command lapses after its duration), not on the driver.
    _drive_until(
        robot,
        lambda: xarm.status()["pose_m_rad"][0] - before[0] >= 0.01,
        "the mock arm to move 1 cm",
        arm=Twist3D(vx=ARM_SPEED),
    )
    robot.arm.stop()
    commanded_s = time.monotonic() - started + 3 * REFRESH_S  # the last command's duration included
    wait_until(lambda: _arm_still(xarm), WAIT_S, "the mock arm to stop")
    after = robot.arm.ee_pose()
    moved = np.subtract(after[:3], before[:3])
    assert 0.01 <= moved[0] <= ARM_SPEED * commanded_s + 1e-3  # along +x, never faster than commanded
    assert np.all(np.abs(moved[1:]) < 0.005)
    truth_mm_rad = xarm.status()["pose_m_rad"]
    assert np.allclose(after[:3], truth_mm_rad[:3], atol=1e-3)


def test_camera_plays_the_recorded_bag(robot: Robot) -> None:
    frames = [robot.camera.async_read(timeout_s=10.0) for _ in range(6)]  # more than the bag holds: it loops
    seqs = [f.seq for f in frames]
    stamps = [f.stamp_ns for f in frames]
    assert seqs == sorted(set(seqs))
    assert all(isinstance(s, int) for s in stamps)
    assert stamps == sorted(set(stamps))
    for frame in frames:
        assert frame.rgb.shape == (180, 320, 3)
        assert frame.rgb.dtype == np.uint8
        assert frame.depth_m.shape == (180, 320)
        assert frame.intrinsics.fx == pytest.approx(227.5)
        assert 1.5 < float(np.median(frame.depth_m)) < 1.65  # the door, 1.6 m ahead


def test_visual_odometry_plays_the_recorded_stream(robot: Robot) -> None:
    assert robot.visual_odometry is not None
    sample = robot.visual_odometry.latest(max_age_s=1.0)
    assert sample.confidence == 3
    assert abs(sample.pose.x) < 0.01
    assert abs(sample.pose.y) < 0.01


# --- a current trip stops arm and base -------------------------------------------------------------


def _trip_while_moving(robot: Robot, ranger: RangerEmulatorProcess, xarm: MockProcess) -> float:
    """Drive base and arm, inject a current spike in the mock, keep commanding until the trip latches.

    Returns the monotonic time at which the trip was seen.
    """
    base_cmd, arm_cmd = BodyTwist(BASE_SPEED, 0.0, 0.0), Twist3D(vx=ARM_SPEED)
    _drive_until(robot, lambda: ranger.snapshot()["vx"] > 0.1, "the base to move", base=base_cmd, arm=arm_cmd)
    # Both commands refreshed until the mock says the arm moves: under the vcan tier's CPU hog one
    # 1 s command could expire before the mock's status showed it (a 20 s wait ran out).
    _drive_until(robot, lambda: xarm.status()["moving"], "the mock arm to move", base=base_cmd, arm=arm_cmd)
    xarm.control.call("spike", joint=0, amps=SPIKE_A, duration_s=SPIKE_S)
    deadline = time.monotonic() + WAIT_S
    while not robot.safety.tripped:
        if time.monotonic() > deadline:
            raise AssertionError("no safety trip after the current spike")
        try:
            _drive(robot, REFRESH_S, base=base_cmd, arm=arm_cmd)
        except SafetyTripError:
            break
    return time.monotonic()


def test_current_spike_trips_the_shared_safety_monitor(
    robot: Robot, ranger: RangerEmulatorProcess, xarm: MockProcess
) -> None:
    _trip_while_moving(robot, ranger, xarm)
    event = robot.safety.event
    assert event is not None
    assert event.joint == 0
    assert event.value_a is not None
    assert event.value_a > 2.0


def test_current_trip_stops_the_arm(robot: Robot, ranger: RangerEmulatorProcess, xarm: MockProcess) -> None:
    _trip_while_moving(robot, ranger, xarm)
    wait_until(lambda: _arm_still(xarm), WAIT_S, "the mock arm to stop after the trip")
    with pytest.raises(SafetyTripError):
        robot.arm.set_ee_twist(Twist3D(vx=ARM_SPEED))


def test_current_trip_makes_the_base_stream_zeros(
    robot: Robot, ranger: RangerEmulatorProcess, xarm: MockProcess, motion_frames: MotionRecorder
) -> None:
    _trip_while_moving(robot, ranger, xarm)
    wait_until(lambda: _base_still(ranger), WAIT_S, "the emulated base to stop after the trip")
    with pytest.raises(SafetyTripError):
        robot.base.set_twist(BodyTwist(BASE_SPEED, 0.0, 0.0))
    watched_from = time.time()  # the clock of the kernel's receive stamps
    wait_until(lambda: len(motion_frames.since(watched_from)) >= 10, WAIT_S, "ten more 0x111 frames")
    after = motion_frames.since(watched_from)
    assert all(_is_zero(m) for m in after), (
        f"nonzero 0x111 after the trip: {[m for m in after if not _is_zero(m)]}"
    )
    assert ranger.snapshot()["vehicle_state"] == 0  # zeros from the driver, not a base fault or timeout


# --- closing ---------------------------------------------------------------------------------------


def test_close_while_moving_leaves_nothing_moving(
    robot: Robot, ranger: RangerEmulatorProcess, xarm: MockProcess, motion_frames: MotionRecorder
) -> None:
    base_cmd, arm_cmd = BodyTwist(BASE_SPEED, 0.0, 0.0), Twist3D(vx=ARM_SPEED)
    _drive_until(robot, lambda: ranger.snapshot()["vx"] > 0.1, "the base to move", base=base_cmd, arm=arm_cmd)
    robot.base.set_twist(base_cmd)
    robot.arm.set_ee_twist(arm_cmd, duration_s=1.0)
    close_within(robot, "the moving robot")
    assert not [t.name for t in threading.enumerate() if t.name.startswith("owmm")]
    wait_until(lambda: _base_still(ranger), WAIT_S, "the emulated base to stop after close")
    wait_until(lambda: _arm_still(xarm), WAIT_S, "the mock arm to stop after close")
    last = motion_frames.since(0.0)[-1]
    assert _is_zero(last)  # the driver's own last word on the bus, not the base's 500 ms timeout
