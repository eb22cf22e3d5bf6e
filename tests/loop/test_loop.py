"""The adaptation loop's logic on fakes: the algorithm's order, safety trips, rewards, resets, progress."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agent.errors import DataError, DeviceError
from agent.loop import LoopConfig, LoopError, PerturbationConfig, PrivilegedGraspTargets, start_pose_for
from agent.safety import SafetyEvent
from agent.trials import ResetReport
from agent.trials.record import PhaseTiming
from agent.types import NO_WIDENING, Pose2D, PrimitiveType, Widening
from tests.loop.fakes import FakeArm, FakeBase, Rig, make_robot

pytestmark = pytest.mark.unit


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    return Rig(tmp_path / "run")


def test_a_run_on_fakes_records_every_trial_and_one_update_per_iteration(rig: Rig) -> None:
    summary = rig.loop.run()
    store = rig.store
    assert (summary.trials, summary.policy_version, store.trial_indices()) == (6, 2, list(range(6)))
    assert [u.trial_indices for u in store.updates()] == [(0, 1, 2), (3, 4, 5)]


def test_with_the_run_batch_each_update_learns_from_every_trial_so_far(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", update_batch="run")
    rig.loop.run()
    assert rig.policy.updates == [(0, 1, 2), (0, 1, 2, 3, 4, 5)]
    assert [u.trial_indices for u in rig.store.updates()] == rig.policy.updates


def test_with_the_successes_batch_each_update_adds_every_earlier_success(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=3, rollouts=2, reward="terminal", update_batch="successes")
    rig.answers.write("1\n-1\n0\n0\n1\n0\n")
    rig.answers.seek(0)
    rig.loop.run()
    assert [s.reward for s in rig.store.summaries()] == [1, -1, 0, 0, 1, 0]
    # the trip (1) and the zeros of iteration 1 (2, 3) stay in their own iteration's update only
    assert rig.policy.updates == [(0, 1), (0, 2, 3), (0, 4, 5)]
    assert [u.trial_indices for u in rig.store.updates()] == rig.policy.updates


def test_the_search_widens_only_the_iteration_after_one_without_a_success(tmp_path: Path) -> None:
    rig = Rig(
        tmp_path / "run",
        iterations=4,
        rollouts=2,
        reward="terminal",
        type_exploration_floor=0.4,
        sign_flip_probability=0.2,
        grasp_lateral_flip_probability=0.5,
    )
    rig.answers.write("0\n-1\n1\n0\n0\n0\n0\n0\n")
    rig.answers.seek(0)
    rig.loop.run()
    assert [s.reward for s in rig.store.summaries()] == [0, -1, 1, 0, 0, 0, 0, 0]
    # iteration 0 is BC's own; 1 follows zeros and a trip; 2 follows a success; 3 follows zeros again
    wide = Widening(0.4, 0.2, grasp_lateral_flip=0.5)
    assert rig.policy.widenings == [NO_WIDENING] * 2 + [wide] * 2 + [NO_WIDENING] * 2 + [wide] * 2
    noted = [
        "exploration floor 0.4, signs flipped with probability 0.2; the grasp's side flipped with 0.5"
        in " ".join(r.notes)
        for r in rig.store.load_trials(range(8))
    ]
    assert noted == [w.widens for w in rig.policy.widenings]


def test_without_a_widening_every_draw_is_the_policys_own(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=2, rollouts=2, reward="terminal")
    rig.answers.write("0\n0\n0\n0\n")
    rig.answers.seek(0)
    rig.loop.run()
    assert rig.policy.widenings == [NO_WIDENING] * 4


def test_the_update_batch_is_validated_on_construction() -> None:
    with pytest.raises(ValueError, match="update_batch"):
        LoopConfig(update_batch="all")  # type: ignore[arg-type]


def test_each_trial_is_sampled_by_the_policy_version_of_its_iteration(rig: Rig) -> None:
    rig.loop.run()
    assert [s.policy_version for s in rig.store.summaries()] == [0, 0, 0, 1, 1, 1]


def test_every_trial_records_the_reward_source_and_both_images(rig: Rig) -> None:
    rig.loop.run()
    records = rig.store.load_trials(range(6))
    assert {r.reward_source for r in records} == {"sim"}
    assert all(r.final_rgb is not None and r.start_rgb.shape == (6, 8, 3) for r in records)


def test_the_final_image_shows_the_opened_door_the_reward_saw(rig: Rig) -> None:
    rig.loop.run()
    for record in rig.store.load_trials(range(6)):
        assert record.final_rgb is not None
        assert (record.final_rgb[3, 3, 0] == 220) == (record.reward == 1)


def test_progress_counts_trials_and_the_running_success_rate(rig: Rig) -> None:
    rig.loop.run()
    rewards = [s.reward for s in rig.store.summaries()]
    assert [(p.trial_number, p.total_trials) for p in rig.progress] == [(i, 6) for i in range(1, 7)]
    assert rig.progress[-1].successes == rewards.count(1)
    assert rig.progress[-1].success_rate == pytest.approx(rewards.count(1) / 6)


def test_the_close_routine_runs_after_each_success_only(rig: Rig) -> None:
    rig.loop.run()
    successes = [s.reward for s in rig.store.summaries()].count(1)
    assert (successes > 0, rig.executor.closes) == (True, successes)


@pytest.mark.parametrize("close_after_trip", [True, False])
def test_the_close_routine_also_runs_after_a_trip_unless_configured_off(
    tmp_path: Path, close_after_trip: bool
) -> None:
    # A trip mid-open can leave the object open (R = -1 all the same): close it before the next start.
    rig = Rig(tmp_path / "run", close_after_trip=close_after_trip)
    rig.executor.trip_on_calls = {1, 3}
    execute = rig.executor.execute

    def opening_then_tripping(robot, action, target):  # type: ignore[no-untyped-def]
        if rig.executor.calls == 1:
            rig.world.is_open = True  # call 1 trips with the door part open; call 3 trips with it shut
        return execute(robot, action, target)

    rig.executor.execute = opening_then_tripping  # type: ignore[method-assign]
    rig.loop.run()
    records = [rig.store.load_trial(i) for i in rig.store.trial_indices()]
    closed = {r.trial_index: r.close.method for r in records if r.close is not None}
    successes = {r.trial_index for r in records if r.reward == 1}
    assert (records[1].reward, records[3].reward) == (-1, -1)
    # The fake trip raises out of the execution before the hook position is known: nothing to retrace,
    # so the (simulated) operator closes trial 1's door; trial 3's was asked about and read shut.
    expected = dict.fromkeys(successes, "scripted") | ({1: "operator"} if close_after_trip else {})
    assert closed == expected
    assert rig.executor.closes == len(successes)
    assert rig.sim.closes == (1 if close_after_trip else 0)


@pytest.mark.parametrize(
    ("hook_travel_m", "leaves_it_ajar", "closes_the_misses"),
    [(0.1, True, True), (0.1, False, False), (0.0, True, False)],
)
def test_a_miss_whose_hook_moved_is_asked_whether_closed_and_closed_when_ajar(
    tmp_path: Path, hook_travel_m: float, leaves_it_ajar: bool, closes_the_misses: bool
) -> None:
    # Issue 19: a pull short of the success travel left a drawer ajar, and every later start frame was
    # refused. A hook that moved asks whether the object reads closed; a hook that stayed put asks nothing.
    rig = Rig(tmp_path / "run")
    rig.executor.hook_travel_m = hook_travel_m
    rig.executor.ajar_on_calls = set(range(6)) if leaves_it_ajar else set()
    rig.loop.run()
    records = rig.store.load_trials(rig.store.trial_indices())
    misses = [r for r in records if r.reward == 0]
    successes = [r for r in records if r.reward == 1]
    assert misses
    assert successes
    assert all(r.close is not None and r.close.method == "scripted" for r in successes)
    closed = [r.close is not None and r.close.method == "scripted" for r in misses]
    assert closed == [closes_the_misses] * len(misses)
    asked = [any("asked whether the object reads closed" in n for n in r.notes) for r in misses]
    assert asked == [hook_travel_m > 0.0] * len(misses)
    assert rig.executor.closes == len(successes) + (len(misses) if closes_the_misses else 0)
    assert rig.world.ajar == (leaves_it_ajar and not closes_the_misses)


def test_each_trial_starts_at_its_seeded_perturbed_pose(rig: Rig) -> None:
    rig.loop.run()
    nominal = rig.store.manifest.nominal_start_pose
    bounds = PerturbationConfig()
    expected = [start_pose_for(i, nominal, 5, bounds) for i in range(6)]
    assert [r.start_pose for r in rig.store.load_trials(range(6))] == expected


def test_the_reset_goes_back_to_the_trial_start_before_the_final_image(rig: Rig) -> None:
    rig.loop.run()
    record = rig.store.load_trial(2)
    assert record.reset is not None
    assert record.reset.goal == record.start_pose
    assert record.reset.error.x == pytest.approx(0.003, abs=1e-3)


def test_a_safety_trip_mid_trial_gives_minus_one_and_the_loop_goes_on(rig: Rig) -> None:
    rig.executor.trip_on_calls = {1}
    rig.loop.run()
    summaries = list(rig.store.summaries())
    tripped = rig.store.load_trial(1)
    assert (tripped.reward, tripped.reward_source, len(tripped.safety_events)) == (-1, "safety", 1)
    assert tripped.safety_events[0].joint == 1
    assert [s.reward_source for s in summaries if s.trial_index != 1] == ["sim"] * 5


def test_a_safety_trip_stops_the_arm_and_the_base(rig: Rig) -> None:
    rig.executor.trip_on_calls = {0}
    arm, base = rig.robot.arm, rig.robot.base
    assert isinstance(arm, FakeArm)
    assert isinstance(base, FakeBase)
    stops_seen: list[tuple[int, int]] = []
    rig.robot.safety.add_stop_hook(lambda: stops_seen.append((arm.stops, base.stops)))
    rig.loop.run()
    assert stops_seen
    assert stops_seen[0][0] >= 1
    assert stops_seen[0][1] >= 1


def test_after_a_trip_the_latch_is_cleared_and_the_robot_reset(rig: Rig) -> None:
    rig.executor.trip_on_calls = {1}
    rig.loop.run()
    tripped = rig.store.load_trial(1)
    assert rig.robot.safety.tripped is False
    assert tripped.reset is not None
    assert tripped.reset.goal == tripped.start_pose
    assert rig.executor.releases == 6


def test_every_trial_moves_the_hook_to_its_look_pose_before_i_s(rig: Rig) -> None:
    rig.loop.run()
    assert rig.executor.looks == len(list(rig.store.summaries())) == 6


def test_a_trip_reported_only_by_the_executor_still_gives_minus_one(rig: Rig) -> None:
    from agent.loop import ExecutionResult

    execute = rig.executor.execute

    def tripping(robot, action, target):  # type: ignore[no-untyped-def]
        execute(robot, action, target)
        return ExecutionResult(safety_event=SafetyEvent(1, "executor watchdog", None, None, None))

    rig.executor.execute = tripping  # type: ignore[method-assign]
    rig.loop.run()
    assert {s.reward for s in rig.store.summaries()} == {-1}


def test_a_trip_raised_without_the_monitor_latch_still_gives_minus_one(rig: Rig) -> None:
    from agent.errors import SafetyTripError

    def raising(robot, action, target):  # type: ignore[no-untyped-def]
        raise SafetyTripError("gripper force limit")

    rig.executor.execute = raising  # type: ignore[method-assign]
    rig.loop.run()
    record = rig.store.load_trial(0)
    assert (record.reward, record.safety_events[0].reason) == (-1, "execute: gripper force limit")


def test_a_trial_without_a_reward_is_kept_but_not_learned_from(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=1, rollouts=3, reward="terminal")
    rig.answers.write("1\n0\n")  # the third trial meets end of input: no reward
    rig.answers.seek(0)
    rig.loop.run()
    assert [s.reward for s in rig.store.summaries()] == [1, 0, None]
    assert rig.policy.updates == [(0, 1)]


def test_an_iteration_without_any_reward_skips_the_update(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=1, rollouts=2, reward="terminal")
    summary = rig.loop.run()
    update = rig.store.updates()[0]
    assert (summary.policy_version, update.skipped, update.to_version, rig.policy.updates) == (0, True, 0, [])


def test_a_finished_run_run_again_does_nothing_more(rig: Rig) -> None:
    rig.loop.run()
    again = Rig(rig.loop.run_dir)
    summary = again.loop.run()
    assert (summary.resumed, summary.trials, again.executor.calls, again.policy.version) == (True, 6, 0, 2)


def test_resuming_with_other_settings_is_refused(rig: Rig, tmp_path: Path) -> None:
    rig.loop.run()
    other = Rig(rig.loop.run_dir, rollouts=4)
    with pytest.raises(DataError, match="same settings"):
        other.loop.run()


def test_a_run_may_go_on_with_another_reward_source(rig: Rig) -> None:
    rig.loop.run()
    again = Rig(rig.loop.run_dir, reward="terminal")
    assert again.loop.run().trials == 6


def test_a_robot_that_cannot_get_ready_fails_its_trials_then_stops_the_run_resumably(rig: Rig) -> None:
    rig.resetter.ready = False
    with pytest.raises(LoopError, match="could not be made ready"):
        rig.loop.run()
    assert (rig.store.trial_indices(), rig.store.read_state().in_flight_trial) == ([0, 1, 2], None)


def test_a_trip_while_getting_ready_is_noted_on_the_trial_not_punished(rig: Rig) -> None:
    rig.resetter.ready = False
    return_to_start = rig.resetter.return_to_start

    def tripping_reset(goal: Pose2D) -> ResetReport:
        if not rig.resetter.ready:  # only the first reset, while getting ready for trial 0
            rig.resetter.ready = True
            rig.robot.safety.trip(SafetyEvent(1, "base bumper", None, None, None))
        return return_to_start(goal)

    rig.resetter.return_to_start = tripping_reset  # type: ignore[method-assign]
    rig.loop.run()
    first = rig.store.load_trial(0)
    assert (first.notes[0], first.reward_source) == ("safety trip while getting ready: base bumper", "sim")


def test_a_device_failure_mid_trial_stops_everything_and_ends_the_run(rig: Rig) -> None:
    def broken(robot, action, target):  # type: ignore[no-untyped-def]
        raise DeviceError("arm link down")

    rig.executor.execute = broken  # type: ignore[method-assign]
    arm, base = rig.robot.arm, rig.robot.base
    assert isinstance(arm, FakeArm)
    assert isinstance(base, FakeBase)
    with pytest.raises(DeviceError, match="link down"):
        rig.loop.run()
    assert (base.sent[-1].is_zero(), arm.stops >= 1) == (True, True)


def test_start_poses_are_seeded_and_within_the_bounds() -> None:
    bounds = PerturbationConfig(max_x_m=0.1, max_y_m=0.02, max_yaw_rad=0.05)
    poses = [start_pose_for(i, Pose2D(1.0, 2.0, 0.0), 9, bounds) for i in range(1, 200)]
    again = [start_pose_for(i, Pose2D(1.0, 2.0, 0.0), 9, bounds) for i in range(1, 200)]
    offsets = np.array([[p.x - 1.0, p.y - 2.0, p.yaw] for p in poses])
    assert poses == again
    assert np.all(np.abs(offsets) <= [0.1, 0.02, 0.05])
    assert np.all(np.abs(offsets).max(axis=0) > [0.09, 0.018, 0.045])


def test_privileged_grasp_targets_come_from_the_simulator_and_say_so() -> None:
    robot = make_robot()
    frame = robot.camera.read()
    target = PrivilegedGraspTargets().grasp_target(robot, frame)
    assert (target.source, target.p_base) == ("privileged", (0.7, 0.0, 0.95))


def test_a_trip_while_resuming_after_a_lost_trial_is_noted_on_the_next_trial(rig: Rig) -> None:
    execute = rig.executor.execute

    def fails_second(robot, action, target):  # type: ignore[no-untyped-def]
        if rig.executor.calls == 1:
            raise DeviceError("arm link down")  # trial 1 is lost in flight
        return execute(robot, action, target)

    rig.executor.execute = fails_second  # type: ignore[method-assign]
    with pytest.raises(DeviceError):
        rig.loop.run()
    again = Rig(rig.loop.run_dir)
    release = again.executor.release

    def tripping_release(robot):  # type: ignore[no-untyped-def]
        if again.executor.releases == 0:  # the resume's release of the lost trial's grasp
            robot.safety.trip(SafetyEvent(1, "gripper stall", None, None, None))
        release(robot)

    again.executor.release = tripping_release  # type: ignore[method-assign]
    again.loop.run()
    resumed = again.store.load_trial(1)
    assert "safety trip while resuming: gripper stall" in resumed.notes
    assert resumed.reward_source == "sim"  # noted, not punished: the trip was not this trial's


@pytest.mark.parametrize(
    ("setting", "handed", "noted", "not_noted"),
    [
        (
            {"tripped_sign_flip_probability": 0.8},
            {"tripped_flip": 0.8},
            "tripped directions (step 0 OPEN",
            "tripped types",
        ),
        (
            {"tripped_type_avoid_probability": 0.5},
            {"tripped_type_avoid": 0.5},
            "tripped types (step 0 OPEN",
            "tripped directions",
        ),
    ],
    ids=["signs-flipped", "types-drawn-again"],
)
def test_what_tripped_is_handed_to_the_next_iterations_draws(
    tmp_path: Path, setting: dict[str, float], handed: dict[str, float], noted: str, not_noted: str
) -> None:
    # Iteration 0: both trials trip in their first primitive (OPEN with the sign each drew); the
    # draws of iteration 1 get those (step, type, sign) with the tripped flip or the type's redraw.
    rig = Rig(tmp_path / "run", iterations=2, rollouts=2, reward="terminal", **setting)
    plain_execute = rig.executor.execute

    def tripping(robot, action, target):  # type: ignore[no-untyped-def]
        result = plain_execute(robot, action, target)
        if rig.executor.calls <= 2:  # the first primitive cut short: only the grasp was timed
            event = SafetyEvent(robot.clock.now_ns(), "joint current over threshold", 5, 6.2, 6.0)
            result = dataclasses.replace(result, safety_event=event, timings=(PhaseTiming("grasp", 1.0),))
        return result

    rig.executor.execute = tripping  # type: ignore[method-assign]
    rig.answers.write("0\n0\n0\n0\n")
    rig.answers.seek(0)
    rig.loop.run()
    first = rig.store.load_trials(range(2))
    assert all(r.safety_events for r in first)
    expected = tuple(
        dict.fromkeys(
            (0, PrimitiveType.OPEN, math.copysign(1.0, r.action.params[0])) for r in first if r.action
        )
    )
    assert rig.policy.widenings[:2] == [NO_WIDENING] * 2
    assert rig.policy.widenings[2:] == [Widening(tripped=expected, **handed)] * 2
    notes = [" ".join(r.notes) for r in rig.store.load_trials(range(2, 4))]
    value = next(iter(handed.values()))
    assert all(noted in n and f"with {value:g}" in n for n in notes)
    assert not any(not_noted in n for n in notes)
