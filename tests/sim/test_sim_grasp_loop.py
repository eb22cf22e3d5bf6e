"""What the adaptation loop does when perception finds no grasp target: on the loop's fakes."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.camera.interface import RGBDFrame
from agent.perception.geometry import PerceptionError
from agent.robot import Robot
from agent.types import GraspTarget
from tests.loop.fakes import FakeArm, FakeBase, FixedGraspTargets, Rig

pytestmark = pytest.mark.unit


class FailingOnTrial:
    """Grasp targets that refuse the `fail_at`-th request (0-based), as perception does on a bad view."""

    def __init__(self, fail_at: int) -> None:
        self.fail_at = fail_at
        self.requests = 0

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        self.requests += 1
        if self.requests - 1 == self.fail_at:
            raise PerceptionError("nothing stands out of the door plane like a handle")
        return FixedGraspTargets().grasp_target(robot, frame)


def test_no_grasp_target_stops_the_run_with_the_perception_error(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.grasp_targets = FailingOnTrial(2)
    with pytest.raises(PerceptionError, match="handle"):
        rig.loop.run()


def test_no_grasp_target_leaves_the_robot_stopped(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.grasp_targets = FailingOnTrial(2)
    arm, base = rig.robot.arm, rig.robot.base
    assert isinstance(arm, FakeArm)
    assert isinstance(base, FakeBase)
    with pytest.raises(PerceptionError):
        rig.loop.run()
    assert (base.sent[-1].is_zero(), arm.stops >= 1) == (True, True)


def test_no_grasp_target_keeps_the_trials_before_and_records_none_in_flight(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.grasp_targets = FailingOnTrial(2)
    with pytest.raises(PerceptionError):
        rig.loop.run()
    assert (rig.store.trial_indices(), rig.store.read_state().in_flight_trial) == ([0, 1], None)


def test_a_run_stopped_for_no_grasp_target_resumes_at_that_trial(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.grasp_targets = FailingOnTrial(2)
    with pytest.raises(PerceptionError):
        rig.loop.run()
    again = Rig(rig.loop.run_dir)
    summary = again.loop.run()
    assert (summary.resumed, summary.trials, again.store.trial_indices()) == (True, 6, list(range(6)))
