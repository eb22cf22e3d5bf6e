"""The close after a trial (agent.loop.trial): the scripted routine, the operator when it fails, the
simulator's reset only when configured, and the record of which closed the object."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agent.adapters import evaluate_policy
from agent.camera.interface import RGBDFrame
from agent.config import AgentConfig
from agent.errors import SafetyTripError
from agent.loop.trial import ObjectLeftOpenError, close_plan
from agent.perception.geometry import PerceptionError
from agent.rewards.oracle import SimOracleRewardSource
from agent.robot import Robot
from agent.trials.record import ClosePlan, TrialRecord
from agent.types import GraspTarget, Pose2D, Twist3D, Vec3
from tests.loop.fakes import FakeExecutor, FixedGraspTargets, Rig

pytestmark = pytest.mark.unit


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    return Rig(tmp_path / "run")


def _records(rig: Rig) -> list:  # type: ignore[type-arg]
    store = rig.store
    return [store.load_trial(i) for i in store.trial_indices()]


def test_every_success_is_closed_by_the_scripted_routine_from_the_plan_the_execution_left(rig: Rig) -> None:
    rig.loop.run()
    records = _records(rig)
    successes = [r for r in records if r.reward == 1]
    assert successes, "the fake policy opens the door on some trials"
    for r in records:
        if r.reward == 1:
            assert r.close is not None
            assert (r.close.method, r.close.scripted_ok) == ("scripted", True)
            assert r.close.operator_requests == 0
            assert not r.close.safety_events
        else:
            assert r.close is None  # nothing opened, nothing tripped: no close
        assert r.close_plan is not None  # the fake's hook closed on the handle every trial
    assert rig.executor.closes == len(successes)
    assert rig.sim.closes == 0  # the simulator's reset never ran
    # The plan is the hook's grasp point (0.7, 0, 0.95 in the base frame the execution started from)
    # in the resetter's frame, and it round-trips through the store.
    first = successes[0]
    assert first.close_plan == rig.executor.close_plans[0]
    assert first.close_plan.grasp_offset == first.action.grasp_offset


def test_a_scripted_close_that_fails_asks_the_operator_and_is_no_safety_trip(rig: Rig) -> None:
    rig.executor.failing_closes = {0}
    rig.loop.run()
    records = _records(rig)
    first_success = next(r for r in records if r.reward == 1)
    close = first_success.close
    assert close is not None
    assert (close.method, close.scripted_ok, close.operator_requests) == ("operator", False, 1)
    assert close.detail == "the fake close slipped off the handle"
    assert first_success.safety_events == ()
    assert first_success.reward == 1
    assert rig.sim.closes == 1  # the simulated operator's hands
    later = [r.close.method for r in records if r.close is not None and r is not first_success]
    assert set(later) <= {"scripted"}


def test_a_trip_during_the_close_is_recorded_with_the_close_not_the_trial(rig: Rig) -> None:
    close_object = rig.executor.close_object

    def tripping(robot: Robot, plan: ClosePlan, target: GraspTarget, resetter: object) -> str | None:
        if rig.executor.closes == 0:
            rig.executor.closes += 1
            robot.arm.amps = (0.5, 9.0, 0.5, 0.5, 0.5, 0.5)  # type: ignore[attr-defined]
            try:
                robot.arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)  # this one trips
                robot.arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)  # refused: latched
            finally:
                robot.arm.amps = (0.5,) * 6  # type: ignore[attr-defined]
        return close_object(robot, plan, target, resetter)  # type: ignore[arg-type]

    rig.executor.close_object = tripping  # type: ignore[method-assign]
    rig.loop.run()
    first_success = next(r for r in _records(rig) if r.reward == 1)
    close = first_success.close
    assert close is not None
    assert len(close.safety_events) == 1
    assert "joint current" in close.safety_events[0].reason
    assert first_success.safety_events == ()
    assert first_success.reward == 1
    assert close.method == "operator"  # the trip cut the routine short: the operator closed it


def test_sim_reset_closes_by_the_simulator_and_says_so(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    rig.loop.config = dataclasses.replace(rig.loop.config, close_routine="sim_reset")
    rig.loop.run()
    closes = [r.close for r in _records(rig) if r.close is not None]
    assert closes
    assert {c.method for c in closes} == {"sim_reset"}
    assert rig.executor.closes == 0
    assert rig.sim.closes == len(closes)


def _hardware_rig(tmp_path: Path, answers: str) -> Rig:
    """A rig whose robot has no simulator: the close asks the reward source (a terminal here)."""
    rig = Rig(tmp_path / "run", iterations=1, rollouts=1, reward="terminal")
    rig.robot.sim = None
    rig.policy.bias = 1.0  # type: ignore[attr-defined]  # the one trial opens the door
    rig.answers.write(answers)
    rig.answers.seek(0)
    return rig


def _the_close(rig: Rig) -> tuple[TrialRecord, tuple[str, bool | None, int]]:
    """Run the rig's one trial; its record, and how it was closed (method, scripted_ok, requests)."""
    rig.loop.run()
    (record,) = _records(rig)
    assert record.close is not None
    return record, (record.close.method, record.close.scripted_ok, record.close.operator_requests)


def test_on_the_robot_the_reward_source_is_asked_whether_the_object_is_closed(tmp_path: Path) -> None:
    rig = _hardware_rig(tmp_path, "+1\n+1\n")  # the reward; "is it closed?" yes
    record, close = _the_close(rig)
    assert record.reward == 1
    assert close == ("scripted", True, 0)


def test_on_the_robot_an_object_left_open_is_closed_by_the_operator_who_confirms(tmp_path: Path) -> None:
    rig = _hardware_rig(tmp_path, "+1\n0\n+1\n")  # reward; closed? no; close it by hand: done
    _, close = _the_close(rig)
    assert close == ("operator", False, 1)


def test_an_object_no_one_closes_stops_the_run_and_no_trial_record_is_written(tmp_path: Path) -> None:
    rig = _hardware_rig(tmp_path, "+1\n0\n")  # then no answer at all (EOF) to each request
    with pytest.raises(ObjectLeftOpenError, match="operator_close_requests"):
        rig.loop.run()
    assert rig.store.trial_indices() == []  # in flight: resumed, the trial runs again
    assert rig.robot.base.sent[-1].is_zero()  # type: ignore[attr-defined]


class _FrontOnTheLine(FixedGraspTargets):
    """A depth whose first surface on the closed handle's normal line is the handle (s = 0) in a frame of
    the shut door, and stands 0.1 m out along the line in a frame of the open one (the fake camera's
    open door: pixel (3, 3) red 220)."""

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        from agent.loop.close_targets import FRONT_LINE_OUT_M

        s_m = 0.1 if frame.rgb[3, 3, 0] == 220 else 0.0
        a, b = np.asarray(outer), np.asarray(inner)
        point = a + (FRONT_LINE_OUT_M - s_m) * (b - a) / np.linalg.norm(b - a)
        return (float(point[0]), float(point[1]), float(point[2]))


def _depth_rig(tmp_path: Path, answers: str) -> Rig:
    rig = _hardware_rig(tmp_path, answers)
    rig.loop.steps.grasp_targets = _FrontOnTheLine()
    return rig


def test_on_the_robot_the_depth_reads_a_closed_object_closed_and_no_one_is_asked(tmp_path: Path) -> None:
    # The reward is the only answer: had "is it closed?" been asked, it would have read no answer (open)
    # and the run would have stopped on an object left open.
    rig = _depth_rig(tmp_path, "+1\n")
    record, close = _the_close(rig)
    assert close == ("scripted", True, 0)
    assert record.close_plan is not None
    assert record.close_plan.closed_front_m == pytest.approx(0.0, abs=1e-9)  # I_s: the handle, stored
    assert any("closed check: the front reads +0.000 m" in n and n.endswith("closed") for n in record.notes)


def test_on_the_robot_the_depth_reads_a_failed_close_open_and_the_operator_closes_it(tmp_path: Path) -> None:
    rig = _depth_rig(tmp_path, "+1\n+1\n")  # the reward; "close it by hand": done
    rig.executor.failing_closes = {0}
    record, close = _the_close(rig)
    assert close == ("operator", False, 1)
    assert any("closed check: the front reads +0.100 m" in n and n.endswith("open") for n in record.notes)


def test_with_closed_check_ask_the_robot_asks_even_where_the_depth_could_tell(tmp_path: Path) -> None:
    rig = _depth_rig(tmp_path, "+1\n+1\n")  # the reward; "is it closed?" yes
    rig.loop.config = dataclasses.replace(rig.loop.config, closed_check="ask")
    record, close = _the_close(rig)
    assert close == ("scripted", True, 0)
    assert not any(n.startswith("closed check") for n in record.notes)


def test_the_close_plan_is_the_hook_grasp_point_in_the_resetter_frame() -> None:
    seen = GraspTarget((0.6, 0.8, 0.9), (-1.0, 0.0, 0.0), "test")
    plan = close_plan(Pose2D(1.0, 2.0, np.pi / 2), (0.5, 0.1, 0.9), (0.0, 0.2, -0.1), seen)
    assert plan.hook_closed == pytest.approx((0.9, 2.5, 0.9))
    assert plan.grasp_offset == (0.0, 0.2, -0.1)
    assert plan.view_distance == pytest.approx(1.0)


def test_a_close_plan_refuses_what_is_not_a_plan() -> None:
    from agent.errors import DataError

    with pytest.raises(DataError, match="finite"):
        ClosePlan(hook_closed=(float("nan"), 0.0, 0.0), grasp_offset=(0.0, 0.0, 0.0))
    with pytest.raises(DataError, match="grasp_offset"):
        ClosePlan(hook_closed=(0.0, 0.0, 0.0), grasp_offset=(2.0, 0.0, 0.0))


# ---- one trial function: the loop and the evaluation close and reset alike


class _CallLog(FakeExecutor):
    def __init__(self, rig: Rig) -> None:
        super().__init__(rig.world)
        self.log: list[str] = []
        self.resetter = rig.resetter

    def execute(self, robot, action, target):  # type: ignore[no-untyped-def]
        self.log.append("execute")
        return super().execute(robot, action, target)

    def release(self, robot: Robot) -> None:
        self.log.append("release")
        super().release(robot)

    def close_object(self, robot, plan, target, resetter):  # type: ignore[no-untyped-def]
        self.log.append("close")
        return super().close_object(robot, plan, target, resetter)


def test_the_loop_and_the_evaluation_run_the_same_trial(tmp_path: Path) -> None:
    learning = Rig(tmp_path / "learn", iterations=1, rollouts=4)
    learning_log = _CallLog(learning)
    learning.loop.steps.executor = learning_log
    learning.loop.run()
    learned = _records(learning)

    evaluating = Rig(tmp_path / "eval", iterations=1, rollouts=4)
    evaluating_log = _CallLog(evaluating)
    config = AgentConfig(adapt=dataclasses.replace(evaluating.loop.config))
    with SimOracleRewardSource(evaluating.sim) as reward:
        trials = evaluate_policy(
            evaluating.robot,
            evaluating.policy,  # type: ignore[arg-type]
            config=config,
            reward_source=reward,
            object_id="door-fake",
            trials=4,
            seed=config.adapt.seed,
            grasp_targets=FixedGraspTargets(),
            executor=evaluating_log,
            resetter=evaluating.resetter,
        )
    # Same seeds, same fakes: the same rewards, the same calls in the same order, the same goals.
    assert [t.reward for t in trials] == [r.reward for r in learned]
    assert evaluating_log.log == learning_log.log
    assert "close" in evaluating_log.log
    assert evaluating.resetter.goals == learning.resetter.goals
    assert [None if t.close is None else t.close.method for t in trials] == [
        None if r.close is None else r.close.method for r in learned
    ]


def test_an_executor_that_raises_a_trip_still_gets_released_and_reset(rig: Rig) -> None:
    def raising(robot: Robot, action: object, target: object) -> None:
        rig.world.is_open = True  # the leaf moved before the trip
        raise SafetyTripError("tripped before the monitor latched")

    rig.executor.execute = raising  # type: ignore[method-assign,assignment]
    rig.loop.run()
    record = _records(rig)[0]
    assert record.reward == -1
    assert record.close_plan is None  # no hook position came back: nothing to retrace
    assert record.close is not None
    assert record.close.method == "operator"
    assert rig.executor.releases >= 1


def test_a_trip_that_left_the_object_shut_needs_no_close(rig: Rig) -> None:
    rig.executor.trip_on_calls = {0}
    rig.policy.bias = -1.0  # the fake door stays shut
    rig.loop.run()
    record = _records(rig)[0]
    assert record.reward == -1
    assert record.close is None  # asked (the joint state here), it read closed
    assert rig.sim.closes == 0


# ---- a slide's close: the handle where the hook let go, when it came straight out


def _plan(released: tuple[float, float, float] | None) -> ClosePlan:
    return ClosePlan(
        hook_closed=(1.0, 0.0, 0.9),
        grasp_offset=(0.0, 0.0, 0.0),
        handle_closed=(1.02, 0.0, 0.88),
        handle_normal=(-1.0, 0.0),  # the front faces the robot, which stands at -x
        hook_released=released,
    )


def test_a_pull_straight_out_of_the_front_is_a_slide_and_an_arc_is_not() -> None:
    assert _plan((0.6, 0.01, 0.9)).pulled_straight(0.1, 0.06)  # 0.4 m out, 1 cm aside
    leaf = 0.5  # rad: a 0.6 m leaf hinged at y = -0.6 turned by 0.5 rad moves its handle on an arc
    arc = (1.0 - 0.6 * np.sin(leaf), -0.6 + 0.6 * np.cos(leaf), 0.9)
    assert not _plan(arc).pulled_straight(0.1, 0.06)  # aside tan(0.25) = 0.26 of out
    assert not _plan((0.97, 0.0, 0.9)).pulled_straight(0.1, 0.06)  # 3 cm: it hardly moved
    assert not _plan(None).pulled_straight(0.1, 0.06)  # a record from before, or a trip mid-pull
    assert _plan((0.6, 0.01, 0.9)).handle_released() == pytest.approx((0.62, 0.01, 0.88))


def test_the_close_plan_keeps_the_seen_handle_and_where_the_hook_let_go_in_the_resetter_frame() -> None:
    seen = GraspTarget((0.6, 0.8, 0.9), (-1.0, 0.0, 0.0), "test")
    plan = close_plan(
        Pose2D(1.0, 2.0, np.pi / 2),
        (0.5, 0.1, 0.9),
        (0.0, 0.2, -0.1),
        seen,
        hook_at_release=(0.2, 0.1, 0.9),
        hook_path=((0.5, 0.1, 0.9), (0.2, 0.1, 0.9)),
    )
    assert plan.handle_closed == pytest.approx((0.2, 2.6, 0.9))
    assert plan.handle_normal == pytest.approx((0.0, -1.0))
    assert plan.hook_released == pytest.approx((0.9, 2.2, 0.9))
    np.testing.assert_allclose(plan.hook_path, [(0.9, 2.5, 0.9), (0.9, 2.2, 0.9)])
    assert plan.pulled_straight(0.1, 0.06)


class _SlideExecutor(FakeExecutor):
    """Pulls the handle 0.3 m straight out (a drawer): where the hook let go is on the grasp's line."""

    def __init__(
        self, rig: Rig, *, let_go_at_x: float = 0.4, released: tuple[float, float, float] | None = None
    ) -> None:
        super().__init__(rig.world)
        self.close_targets: list[GraspTarget] = []
        self.faced = 0
        self.released = released or (let_go_at_x, 0.0, 0.95)
        self.last_motion = ""  # "execute", "face" or "close"

    def execute(self, robot, action, target):  # type: ignore[no-untyped-def]
        self.last_motion = "execute"
        result = super().execute(robot, action, target)
        return dataclasses.replace(result, hook_at_release=self.released)

    def face(self, robot, target, offset, distance):  # type: ignore[no-untyped-def]
        self.faced += 1
        self.last_motion = "face"
        return super().face(robot, target, offset, distance)

    def close_object(self, robot, plan, target, resetter):  # type: ignore[no-untyped-def]
        self.close_targets.append(target)
        self.last_motion = "close"
        return super().close_object(robot, plan, target, resetter)


class _DepthOnTheLine(FixedGraspTargets):
    """A depth image that shows one surface, at `surface` (base frame), or none: the line search
    answers with the point of the line nearest it when the line passes within 1 cm."""

    def __init__(self, surface: tuple[float, float, float] | None) -> None:
        self.surface = surface
        self.searches: list[tuple[Vec3, Vec3]] = []

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        self.searches.append((outer, inner))
        if self.surface is None:
            return None
        a, b, q = np.asarray(outer), np.asarray(inner), np.asarray(self.surface)
        t = float(np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
        nearest = a + t * (b - a)
        return tuple(float(v) for v in nearest) if np.linalg.norm(nearest - q) < 0.01 else None  # type: ignore[return-value]


def _slide_rig(
    rig: Rig, surface: tuple[float, float, float] | None, *, let_go_at_x: float = 0.4
) -> _SlideExecutor:
    rig.loop.steps.config = dataclasses.replace(rig.loop.steps.config, close_retrace_max_lateral=0.1)
    rig.loop.steps.grasp_targets = _DepthOnTheLine(surface)
    executor = _SlideExecutor(rig, let_go_at_x=let_go_at_x)
    rig.loop.steps.executor = executor
    return executor


def test_a_slide_is_closed_where_its_line_meets_the_handle_without_segmenting_it(rig: Rig) -> None:
    # The fake resetter returns the base to the trial's start, so the handle seen at (0.7, 0, 0.95)
    # and pulled 0.3 m out is at (0.4, 0, 0.95) from there; the depth shows it there.
    executor = _slide_rig(rig, (0.4, 0.0, 0.95))
    rig.loop.run()
    successes = [r for r in _records(rig) if r.reward == 1]
    assert successes
    assert executor.faced == 0  # no look, no facing the leaf: the handle's place is known
    for record, target in zip(successes, executor.close_targets, strict=True):
        assert record.close is not None
        assert (record.close.method, record.close.scripted_ok) == ("scripted", True)
        assert target.source == "retrace"
        assert target.p_base == pytest.approx((0.4, 0.0, 0.95), abs=1e-6)
        assert target.n_base == pytest.approx((-1.0, 0.0, 0.0))
        assert any(
            "came straight out" in note and "found on its line 0.30 m out" in note for note in record.notes
        )
        assert record.close_plan is not None
        assert record.close_plan.hook_released is not None  # and the store kept it


def test_a_pull_past_the_end_stop_finds_the_handle_short_of_where_the_hook_let_go(rig: Rig) -> None:
    # The hook went on 0.6 m out and slipped off; the drawer stopped at 0.3 m, where the depth shows it.
    executor = _slide_rig(rig, (0.4, 0.0, 0.95), let_go_at_x=0.1)
    rig.loop.run()
    targets = executor.close_targets
    assert targets
    assert all(t.source == "retrace" for t in targets)
    assert all(t.p_base == pytest.approx((0.4, 0.0, 0.95), abs=1e-6) for t in targets)
    outer, inner = rig.loop.steps.grasp_targets.searches[0]  # type: ignore[attr-defined]
    # Searched from 5 cm beyond where the hook let go in to 6 cm from closed (the handle seen at 0.7).
    assert outer == pytest.approx((0.05, 0.0, 0.95), abs=1e-6)
    assert inner == pytest.approx((0.64, 0.0, 0.95), abs=1e-6)


def test_a_slide_whose_line_shows_nothing_is_looked_for_from_further_back_then_by_perception(
    rig: Rig,
) -> None:
    executor = _slide_rig(rig, None)
    rig.loop.run()
    successes = [r for r in _records(rig) if r.reward == 1]
    assert successes
    assert all(t.source == "fake" for t in executor.close_targets)  # perception's open-object target
    searches = rig.loop.steps.grasp_targets.searches  # type: ignore[attr-defined]
    assert len(searches) == 2 * len(successes)  # from where I_f was seen, then close_look_back_m back
    assert all(any("no surface lies on its line in 2 views" in n for n in r.notes) for r in successes)
    # Each second view stepped 0.4 m back and came back to where I_f was seen before perception looked.
    goals = rig.loop.steps.resetter.goals  # type: ignore[attr-defined]
    steps_back = [i for i, g in enumerate(goals) if g.x < -0.3]
    assert len(steps_back) == len(successes)
    assert all(goals[i + 1].x == pytest.approx(goals[i].x + 0.4, abs=0.01) for i in steps_back)


def test_with_the_slide_route_off_a_drawer_goes_the_perception_route(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    assert rig.loop.steps.config.close_retrace_max_lateral == 0.1  # on by default
    rig.loop.steps.config = dataclasses.replace(rig.loop.steps.config, close_retrace_max_lateral=0.0)
    executor = _SlideExecutor(rig)
    rig.loop.steps.executor = executor
    rig.loop.run()
    assert executor.close_targets
    assert all(t.source == "fake" for t in executor.close_targets)  # perception's open-object target


# ---- a leaf whose handle perception cannot see open: found on the arc it travels

LEAF_TURNED_RAD = 0.8
# The hook grasped at (0.7, 0, 0.95) with the front facing -x; a 0.6 m leaf hinged at (0.7, -0.6).
LEAF_HANDLE = (0.7 - 0.6 * np.sin(LEAF_TURNED_RAD), -0.6 + 0.6 * np.cos(LEAF_TURNED_RAD), 0.95)


class _BlindOnTheOpenLeaf(_DepthOnTheLine):
    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        raise PerceptionError("nothing stands out of the door plane like a handle")  # a knob edge-on


def _leaf_rig(rig: Rig, surface: tuple[float, float, float] | None, *, arc_search: bool) -> _SlideExecutor:
    rig.loop.steps.config = dataclasses.replace(
        rig.loop.steps.config, close_retrace_max_lateral=0.1, close_arc_search=arc_search
    )
    rig.loop.steps.grasp_targets = _BlindOnTheOpenLeaf(surface)
    executor = _SlideExecutor(rig, released=LEAF_HANDLE)
    rig.loop.steps.executor = executor
    return executor


def test_a_leaf_perception_cannot_see_open_is_closed_from_its_handle_on_the_arc(rig: Rig) -> None:
    executor = _leaf_rig(rig, LEAF_HANDLE, arc_search=True)
    rig.loop.run()
    successes = [r for r in _records(rig) if r.reward == 1]
    assert successes
    assert len(executor.close_targets) == len(successes)
    for record, target in zip(successes, executor.close_targets, strict=True):
        assert record.close is not None
        assert (record.close.method, record.close.scripted_ok) == ("scripted", True)
        assert target.source == "arc"
        assert target.p_base == pytest.approx(LEAF_HANDLE, abs=0.01)  # on a 0.05 rad chord of the arc
        # The turned leaf's normal: -x turned 0.8 rad, square to the hinge-to-handle line.
        turned_normal = (-np.cos(LEAF_TURNED_RAD), -np.sin(LEAF_TURNED_RAD), 0.0)
        assert target.n_base == pytest.approx(turned_normal, abs=0.03)
        assert any("found on its arc (radius 0.60 m)" in note for note in record.notes)


def test_without_the_arc_search_or_with_nothing_on_the_arc_the_operator_is_asked(tmp_path: Path) -> None:
    for name, surface, arc_search in (("off", LEAF_HANDLE, False), ("empty", None, True)):
        rig = Rig(tmp_path / name)
        executor = _leaf_rig(rig, surface, arc_search=arc_search)
        rig.loop.run()
        successes = [r for r in _records(rig) if r.reward == 1]
        assert successes
        assert executor.close_targets == []  # no target: the routine never grasped
        assert all(r.close is not None and r.close.method == "operator" for r in successes)


class _SeesOnceFaced(_BlindOnTheOpenLeaf):
    """Blind on the open leaf but for one look right after each time the executor faced it."""

    def __init__(
        self, surface: tuple[float, float, float] | None, executor: _SlideExecutor | None = None
    ) -> None:
        super().__init__(surface)
        self.executor = executor
        self.seen_after = 0  # faces already looked after

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        if self.executor is not None and self.executor.faced > self.seen_after:
            self.seen_after = self.executor.faced
            return GraspTarget(
                LEAF_HANDLE, (-np.cos(LEAF_TURNED_RAD), -np.sin(LEAF_TURNED_RAD), 0.0), "square-on"
            )
        return super().open_grasp_target(robot, frame)


def test_with_close_arc_face_the_arcs_target_is_faced_and_looked_at_square_on(tmp_path: Path) -> None:
    # After a full pull the arc's first surface is the leaf's face short of the handle (issue 21): the
    # option faces it, and grasps what perception sees from there; blind there too, the arc again.
    for name, sees in (("sees", True), ("blind", False)):
        rig = Rig(tmp_path / name)
        executor = _leaf_rig(rig, LEAF_HANDLE, arc_search=True)
        rig.loop.steps.config = dataclasses.replace(rig.loop.steps.config, close_arc_face=True)
        targets = _SeesOnceFaced(LEAF_HANDLE, executor if sees else None)
        rig.loop.steps.grasp_targets = targets
        rig.loop.run()
        successes = [r for r in _records(rig) if r.reward == 1]
        assert successes
        assert executor.faced == len(successes)  # each arc target faced once
        assert [t.source for t in executor.close_targets] == ["square-on" if sees else "arc"] * len(successes)
        found_on_arc = [sum("found on its arc" in n for n in r.notes) for r in successes]
        assert found_on_arc == [1 if sees else 2] * len(successes)


class _BlindOnceFaced(_BlindOnTheOpenLeaf):
    """The depth shows the leaf's arc point but for the looks after the executor faced it and before it
    grasped (a push leaf's face-on pose stands in the doorway's line: issue 21)."""

    def __init__(self, surface: tuple[float, float, float] | None, executor: _SlideExecutor) -> None:
        super().__init__(surface)
        self.executor = executor

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        if self.executor.last_motion == "face":
            return None
        return super().surface_on_line(robot, frame, outer, inner)


def test_with_the_unfaced_fallback_the_arcs_point_is_grasped_where_it_was_seen(tmp_path: Path) -> None:
    for name, fallback in (("off", False), ("on", True)):
        rig = Rig(tmp_path / name)
        executor = _leaf_rig(rig, LEAF_HANDLE, arc_search=True)
        rig.loop.steps.config = dataclasses.replace(
            rig.loop.steps.config, close_arc_face=True, close_arc_unfaced_fallback=fallback
        )
        rig.loop.steps.grasp_targets = _BlindOnceFaced(LEAF_HANDLE, executor)
        rig.loop.run()
        successes = [r for r in _records(rig) if r.reward == 1]
        assert successes
        assert executor.faced == len(successes)
        methods = [r.close.method if r.close else None for r in successes]
        if not fallback:  # blind once faced, and nothing on the arc from there: the operator's
            assert executor.close_targets == []
            assert methods == ["operator"] * len(successes)
            continue
        assert methods == ["scripted"] * len(successes)
        assert [t.source for t in executor.close_targets] == ["arc"] * len(successes)
        for target in executor.close_targets:
            assert target.p_base == pytest.approx(LEAF_HANDLE, abs=0.01)
        assert all(any("back to where the arc's point was seen" in n for n in r.notes) for r in successes)
