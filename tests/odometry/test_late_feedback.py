"""Servos on wheel feedback that a loaded machine reads late: the command history that carries a late
pose to now, and the primitives' alignment servo, judged by the kinematic base's truth."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from agent.base.command_history import CommandHistory
from agent.primitives.config import PrimitiveConfig
from agent.primitives.executor import PrimitiveExecutor
from agent.types import BodyTwist, Pose2D
from harness.odometry_sim import KinematicBase, SteppedClock

pytestmark = pytest.mark.unit

S = 1_000_000_000  # ns


def test_a_pose_is_carried_by_every_twist_held_after_its_stamp() -> None:
    history = CommandHistory()
    history.record(0, BodyTwist(0.2, 0.0, 0.0))
    history.record(2 * S, BodyTwist(0.0, 0.1, 0.0))
    history.record(3 * S, BodyTwist(0.0, 0.0, 0.0))
    # Measured at 1 s: 1 s more of 0.2 m/s forward, then 1 s of 0.1 m/s to the left, then still.
    carried = history.carried(Pose2D(0.2, 0.0, 0.0), 1 * S, 5 * S)
    assert carried.x == pytest.approx(0.4)
    assert carried.y == pytest.approx(0.1)
    assert carried.yaw == pytest.approx(0.0)


def test_a_measurement_newer_than_every_command_is_kept_as_it_is() -> None:
    history = CommandHistory()
    history.record(0, BodyTwist(0.3, 0.0, 0.2))
    pose = Pose2D(1.0, 2.0, 0.5)
    assert history.carried(pose, 4 * S, 4 * S) == pose


def test_a_turn_after_the_stamp_bends_the_carried_path() -> None:
    history = CommandHistory()
    history.record(0, BodyTwist(0.1, 0.0, math.pi / 2))  # a quarter circle of radius 0.1/(pi/2) in 1 s
    carried = history.carried(Pose2D(0.0, 0.0, 0.0), 0, 1 * S)
    radius = 0.1 / (math.pi / 2)
    assert (carried.x, carried.y, carried.yaw) == pytest.approx((radius, radius, math.pi / 2))


def _rig(lag_s: float) -> tuple[SimpleNamespace, KinematicBase]:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock, feedback_lag_s=lag_s).open()
    clock.sleep(lag_s + 0.1)  # the first reports have reached the reader
    return SimpleNamespace(base=base, clock=clock), base


@pytest.mark.parametrize("lag_s", [0.5, 1.5])
def test_the_alignment_servo_reaches_its_goal_by_the_truth_when_feedback_is_read_late(lag_s: float) -> None:
    robot, base = _rig(lag_s)
    executor = PrimitiveExecutor(PrimitiveConfig(base_timeout_s=30.0))
    goal = Pose2D(0.30, -0.10, 0.2)
    assert executor._drive_to(robot, goal)  # type: ignore[arg-type]
    truth = base.true_pose()
    tolerance = executor.config.base_tolerance
    assert math.hypot(truth.x - goal.x, truth.y - goal.y) < tolerance, truth
    assert abs(truth.yaw - goal.yaw) < tolerance, truth
    assert base.true_twist() == BodyTwist(0.0, 0.0, 0.0)  # left standing


def test_with_current_feedback_the_servo_returns_at_the_goal_without_waiting_for_rest(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The simulator's feedback is never late: its alignments run exactly as before the late path.
    robot, base = _rig(0.0)
    executor = PrimitiveExecutor()

    def no_wait(*_: object) -> None:
        raise AssertionError("waited for rest on current feedback")

    monkeypatch.setattr(executor, "_at_rest", no_wait)
    goal = Pose2D(0.2, 0.0, 0.0)
    assert executor._drive_to(robot, goal)  # type: ignore[arg-type]
    assert math.hypot(base.true_pose().x - goal.x, base.true_pose().y) < 0.02
