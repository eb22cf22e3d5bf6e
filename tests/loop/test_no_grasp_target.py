"""What the adaptation loop does when perception finds no grasp target: on the loop's fakes (the fresh
views and the failed trial in detail: test_trial_trouble.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.camera.interface import RGBDFrame
from agent.loop import RunStoppedError
from agent.perception.geometry import PerceptionError
from agent.robot import Robot
from agent.types import GraspTarget, Vec3
from tests.loop.fakes import FakeArm, FakeBase, FixedGraspTargets, Rig

pytestmark = pytest.mark.unit


class RefusingRequests:
    """Grasp targets that refuse the requests numbered in `refuse` (0-based), as perception does on a
    bad view, and serve a fixed target otherwise. The close's requests (`open_grasp_target`) are
    served and not counted."""

    def __init__(self, refuse: set[int]) -> None:
        self.refuse = refuse
        self.requests = 0

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        self.requests += 1
        if self.requests - 1 in self.refuse:
            raise PerceptionError("nothing stands out of the door plane like a handle")
        return FixedGraspTargets().grasp_target(robot, frame)

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return FixedGraspTargets().open_grasp_target(robot, frame)

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        return None  # no depth to search: a slide's close goes the perception route


def _refusing_from_trial_2(rig: Rig) -> RefusingRequests:
    # Trials 0 and 1 take one request each; from trial 2 on, every frame of every view is refused.
    source = RefusingRequests(set(range(2, 10_000)))
    rig.loop.steps.grasp_targets = source
    return source


def test_a_refused_start_frame_is_retried_on_a_fresh_frame_and_noted(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.steps.grasp_targets = RefusingRequests({1})  # trial 1's first frame
    summary = rig.loop.run()
    notes = rig.store.load_trial(1).notes
    assert summary.trials == 6
    assert [n for n in notes if "grasp target" in n] == [
        "no grasp target in start frame 1: nothing stands out of the door plane like a handle"
    ]


def test_refusals_from_every_view_of_trials_in_a_row_stop_the_run_after_the_limit(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    source = _refusing_from_trial_2(rig)
    with pytest.raises(RunStoppedError, match=r"consecutive failed trials.*handle"):
        rig.loop.run()
    cfg = rig.loop.config
    per_trial = (1 + cfg.view_steps.views) * cfg.grasp_target_attempts
    assert source.requests == 2 + cfg.max_consecutive_failed_trials * per_trial


def test_no_grasp_target_leaves_the_robot_stopped(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    _refusing_from_trial_2(rig)
    arm, base = rig.robot.arm, rig.robot.base
    assert isinstance(arm, FakeArm)
    assert isinstance(base, FakeBase)
    with pytest.raises(RunStoppedError):
        rig.loop.run()
    assert (base.sent[-1].is_zero(), arm.stops >= 1) == (True, True)


def test_no_grasp_target_keeps_every_trial_and_records_none_in_flight(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    _refusing_from_trial_2(rig)
    with pytest.raises(RunStoppedError):
        rig.loop.run()
    failed = [i for i in rig.store.trial_indices() if rig.store.load_trial(i).failed]
    assert (rig.store.trial_indices(), failed) == ([0, 1, 2, 3, 4], [2, 3, 4])
    assert rig.store.read_state().in_flight_trial is None


def test_a_run_stopped_for_no_grasp_target_resumes_at_the_next_trial(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    _refusing_from_trial_2(rig)
    with pytest.raises(RunStoppedError):
        rig.loop.run()
    again = Rig(rig.loop.run_dir)
    summary = again.loop.run()
    assert (summary.resumed, summary.trials, again.store.trial_indices()) == (True, 6, list(range(6)))
    assert again.executor.calls == 1  # only trial 5 was left to run


def test_with_an_aside_pose_a_refused_start_pose_is_seen_again_with_the_hook_aside_before_any_step(
    tmp_path: Path,
) -> None:
    rig = Rig(tmp_path / "run")
    rig.executor.aside = True
    attempts = rig.loop.config.grasp_target_attempts
    rig.loop.steps.grasp_targets = RefusingRequests(set(range(1, 1 + attempts)))  # trial 1's start frames
    base = rig.robot.base
    assert isinstance(base, FakeBase)
    rig.loop.run()
    record = rig.store.load_trial(1)
    assert not record.failed
    assert rig.executor.look_asides == 1
    assert "the hook moved aside for another view" in record.notes
    assert not [n for n in record.notes if n.startswith("fresh view")]  # found before any base step
    assert (
        record.notes.count(
            "no grasp target in start frame 1: nothing stands out of the door plane like a handle"
        )
        == 1
    )


def test_an_aside_view_is_one_more_pose_before_the_run_stops(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.executor.aside = True
    source = _refusing_from_trial_2(rig)
    with pytest.raises(RunStoppedError):
        rig.loop.run()
    cfg = rig.loop.config
    per_trial = (2 + cfg.view_steps.views) * cfg.grasp_target_attempts
    assert source.requests == 2 + cfg.max_consecutive_failed_trials * per_trial
    assert rig.executor.look_asides == cfg.max_consecutive_failed_trials
