"""One trial's trouble does not stop a run (issue 19): fresh views after perception refuses, retried
resets with the arm backing off, failed trials recorded, and the few causes that do stop a run."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.errors import DeviceError
from agent.loop import DeviceFaultStopError, LoopConfig, RunStoppedError, ViewStepConfig
from agent.loop.config import view_pose_for
from agent.safety import SafetyEvent
from agent.trials import FAILED_REWARD_SOURCE, ResetReport
from agent.types import Pose2D
from tests.loop.fakes import Rig
from tests.loop.test_no_grasp_target import RefusingRequests

pytestmark = pytest.mark.unit

HANDLE = "nothing stands out of the door plane like a handle"


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    return Rig(tmp_path / "run")


def _attempts(rig: Rig) -> int:
    return rig.loop.config.grasp_target_attempts


def _views(rig: Rig) -> int:
    return rig.loop.config.view_steps.views


# ---- perception refuses


def test_a_start_refused_on_every_frame_is_seen_from_a_step_away_and_the_trial_runs(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    # trial 0 takes request 0; trial 1's start-pose frames are requests 1..attempts, all refused
    rig.loop.steps.grasp_targets = RefusingRequests(set(range(1, 1 + _attempts(rig))))
    summary = rig.loop.run()
    trial = rig.store.load_trial(1)
    cfg = rig.loop.config
    start = rig.store.load_trial(0).next_start_pose
    view = view_pose_for(start, 1, 1, cfg.seed, cfg.view_steps)
    assert (summary.trials, trial.failed, trial.start_pose) == (6, False, view)
    assert view in rig.resetter.goals  # the base stepped there before the fresh view
    assert f"fresh view 1: stepping to x {view.x:+.3f} m, y {view.y:+.3f} m, yaw {view.yaw:+.3f} rad" in (
        trial.notes
    )
    assert rig.executor.calls == 6


def test_the_view_steps_stay_within_their_bounds_of_the_start_pose() -> None:
    bounds = ViewStepConfig(views=2, max_x_m=0.05, max_y_m=0.02, max_yaw_rad=0.04)
    start = Pose2D(1.0, -0.5, 0.3)
    offsets = [view_pose_for(start, i, v, 3, bounds).relative_to(start) for i in range(50) for v in (1, 2)]
    assert all(abs(o.x) <= 0.05 + 1e-12 and abs(o.y) <= 0.02 + 1e-12 for o in offsets)
    assert all(abs(o.yaw) <= 0.04 + 1e-12 for o in offsets)
    assert len(set(offsets)) == len(offsets)  # a fresh place for every view of every trial


def test_a_start_refused_from_every_view_is_a_failed_trial_and_the_run_goes_on(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    refused = (1 + _views(rig)) * _attempts(rig)
    source = RefusingRequests(set(range(2, 2 + refused)))  # every frame of trial 2
    rig.loop.steps.grasp_targets = source
    summary = rig.loop.run()
    failed = rig.store.load_trial(2)
    assert summary.trials == 6
    assert source.requests == 5 + refused  # the five trials that ran took one frame each
    assert (failed.failure is not None, failed.reward, failed.reward_source) == (
        True,
        0,
        FAILED_REWARD_SOURCE,
    )
    assert failed.failure is not None
    assert failed.failure.kind == "no_grasp_target"
    assert HANDLE in failed.failure.reason
    assert HANDLE in failed.reward_reason
    assert (failed.action, failed.grasp_target, failed.safety_events) == (None, None, ())
    assert rig.executor.calls == 5  # nothing was executed on the failed trial


def test_a_failed_trial_counts_as_a_failure_but_no_update_learns_from_it(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    refused = (1 + _views(rig)) * _attempts(rig)
    rig.loop.steps.grasp_targets = RefusingRequests(set(range(2, 2 + refused)))
    summary = rig.loop.run()
    assert rig.policy.updates == [(0, 1), (3, 4, 5)]  # iteration 0's update without trial 2
    assert summary.per_iteration[0][1] == 3  # three rewarded trials: the failed one counts as 0
    assert [u.trial_indices for u in rig.store.updates()] == [(0, 1, 2), (3, 4, 5)]  # the batch as before


def test_views_zero_records_the_failed_trial_without_moving(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.config = LoopConfig(
        iterations=2,
        rollouts_per_iteration=3,
        seed=5,
        update_batch="iteration",
        view_steps=ViewStepConfig(views=0),
    )
    rig.loop.steps.grasp_targets = RefusingRequests(set(range(2, 2 + _attempts(rig))))
    rig.loop.run()
    failed = rig.store.load_trial(2)
    assert failed.failure is not None
    assert failed.failure.kind == "no_grasp_target"
    assert not [n for n in failed.notes if n.startswith("fresh view")]


# ---- resets


def test_a_robot_not_ready_is_reset_again_and_the_trial_runs_once_it_is(rig: Rig) -> None:
    rig.resetter.ready = False
    return_to_start = rig.resetter.return_to_start
    tries: list[Pose2D] = []

    def ready_on_second_try(goal: Pose2D) -> ResetReport:
        tries.append(goal)
        if len(tries) == 2:
            rig.resetter.ready = True
        return return_to_start(goal)

    rig.resetter.return_to_start = ready_on_second_try  # type: ignore[method-assign]
    rig.loop.run()
    first = rig.store.load_trial(0)
    assert (first.failed, tries[:2]) == (False, [first.start_pose, first.start_pose])


def test_resets_that_trip_in_a_row_back_the_arm_off_before_the_base_moves_again(rig: Rig) -> None:
    rig.resetter.ready = False
    calls: list[str] = []
    return_to_start, release = rig.resetter.return_to_start, rig.executor.release

    def tripping_reset(goal: Pose2D) -> ResetReport:
        calls.append("reset")
        if calls.count("reset") <= 2:  # the hook is caught: the first two resets trip on joint current
            rig.robot.safety.trip(SafetyEvent(1, f"joint current over threshold ({len(calls)})", 2, 7.0, 6.0))
        else:
            rig.resetter.ready = True
        return return_to_start(goal)

    def recorded_release(robot):  # type: ignore[no-untyped-def]
        calls.append("arm back off")
        release(robot)

    rig.resetter.return_to_start = tripping_reset  # type: ignore[method-assign]
    rig.executor.release = recorded_release  # type: ignore[method-assign]
    rig.loop.run()
    first = rig.store.load_trial(0)
    assert calls[:4] == ["reset", "reset", "arm back off", "reset"]
    assert "the arm backed off to its ready pose after 2 resets tripped" in first.notes
    assert (first.failed, first.safety_events) == (False, ())  # noted, not punished: the policy had not acted


def test_a_single_tripped_reset_does_not_back_the_arm_off(rig: Rig) -> None:
    rig.resetter.ready = False
    calls: list[str] = []
    return_to_start, release = rig.resetter.return_to_start, rig.executor.release

    def trips_once(goal: Pose2D) -> ResetReport:
        calls.append("reset")
        if len(calls) == 1:
            rig.robot.safety.trip(SafetyEvent(1, "joint current over threshold", 2, 7.0, 6.0))
        else:
            rig.resetter.ready = True
        return return_to_start(goal)

    def recorded_release(robot):  # type: ignore[no-untyped-def]
        calls.append("release")
        release(robot)

    rig.resetter.return_to_start = trips_once  # type: ignore[method-assign]
    rig.executor.release = recorded_release  # type: ignore[method-assign]
    rig.loop.run()
    assert calls[:3] == ["reset", "reset", "release"]  # the release is trial 0's own, after executing


def test_a_robot_that_never_gets_ready_fails_its_trials_then_stops_the_run_saying_why(rig: Rig) -> None:
    rig.resetter.ready = False
    limit = rig.loop.config.max_consecutive_failed_trials
    with pytest.raises(RunStoppedError, match=f"consecutive failed trials.* {limit} trials in a row") as info:
        rig.loop.run()
    assert info.value.cause == "consecutive_failures"
    assert "could not be made ready" in str(info.value)
    records = [rig.store.load_trial(i) for i in rig.store.trial_indices()]
    assert [(r.failure.kind if r.failure else None, r.reward) for r in records] == [("not_ready", 0)] * limit
    assert (rig.executor.calls, rig.store.read_state().in_flight_trial) == (0, None)


def test_a_success_between_failures_resets_the_count(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=2, rollouts=3)
    per_trial = (1 + _views(rig)) * _attempts(rig)
    # trials 0, 1 fail; trial 2 runs (one frame); trials 3, 4 fail; trial 5 runs: never 3 in a row
    refused = set(range(2 * per_trial)) | set(range(2 * per_trial + 1, 4 * per_trial + 1))
    rig.loop.steps.grasp_targets = RefusingRequests(refused)
    summary = rig.loop.run()
    failed = [i for i in rig.store.trial_indices() if rig.store.load_trial(i).failed]
    assert (summary.trials, failed) == (6, [0, 1, 3, 4])


def test_a_run_stopped_for_failed_trials_resumes_and_finishes_once_the_trouble_is_gone(rig: Rig) -> None:
    rig.resetter.ready = False
    with pytest.raises(RunStoppedError):
        rig.loop.run()
    again = Rig(rig.loop.run_dir)
    summary = again.loop.run()
    failed = [i for i in again.store.trial_indices() if again.store.load_trial(i).failed]
    assert (summary.resumed, summary.trials, failed) == (True, 6, [0, 1, 2])


# ---- what still stops a run at once


def test_a_device_fault_stops_the_run_at_once_and_says_so(rig: Rig) -> None:
    def broken(robot, action, target):  # type: ignore[no-untyped-def]
        raise DeviceError("arm link down")

    rig.executor.execute = broken  # type: ignore[method-assign]
    with pytest.raises(
        DeviceFaultStopError, match=r"^device fault: run run stopped at trial 1 of 6: arm link"
    ) as info:
        rig.loop.run()
    assert (info.value.cause, isinstance(info.value, DeviceError)) == ("device_fault", True)
    assert isinstance(info.value.__cause__, DeviceError)
    assert (rig.store.trial_indices(), rig.store.read_state().in_flight_trial) == ([], 0)


def test_an_operator_stop_goes_on_as_itself_with_a_note_saying_so(rig: Rig) -> None:
    def interrupted(robot, action, target):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    rig.executor.execute = interrupted  # type: ignore[method-assign]
    with pytest.raises(KeyboardInterrupt) as info:
        rig.loop.run()
    assert info.value.__notes__ == ["operator stop: run run stopped at trial 1 of 6"]
    assert rig.store.trial_indices() == []


# ---- config


@pytest.mark.parametrize(
    "bad",
    [
        {"max_consecutive_failed_trials": 0},
        {"reset_trips_before_arm_backoff": 0},
    ],
)
def test_the_loop_config_refuses_counts_below_one(bad: dict[str, int]) -> None:
    with pytest.raises(ValueError, match=f"{next(iter(bad))} = 0: expected >= 1"):
        LoopConfig(**bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"views": -1}, "views = -1"),
        ({"max_x_m": float("nan")}, "max_x_m = nan"),
        ({"max_y_m": 0.5}, r"max_y_m = 0.5: expected \[0, 0.3\] m"),
        ({"max_yaw_rad": 0.6}, r"max_yaw_rad = 0.6: expected \[0, 0.5\] rad"),
    ],
)
def test_the_view_step_config_refuses_what_is_no_small_step(bad: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ViewStepConfig(**bad)  # type: ignore[arg-type]
