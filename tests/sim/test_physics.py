"""Physical honesty: success comes from the joints, wrong actions fail by physics, runs repeat."""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p
import pytest

from agent.primitives import PrimitiveConfig
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from harness.backend import DEFAULT_CURRENT_THRESHOLDS_A, SimRobotOptions, open_sim_robot, world_of
from harness.catalogue import TEST_OBJECTS, TRAINING_OBJECTS, get_object
from harness.expert import expert_action, run_trial
from harness.objects import LEAF_LINK
from tests.sim.conftest import expert_trial

pytestmark = pytest.mark.sim


def _action(object_id: str, seed: int = 0):  # type: ignore[no-untyped-def]
    return expert_action(get_object(object_id), PrimitiveConfig(), np.random.default_rng(seed))


@pytest.mark.parametrize("object_id", ["train-A1", "train-B2", "train-C3", "train-D1"])
def test_the_expert_opens_a_training_object(object_id: str) -> None:
    outcome = expert_trial(object_id, seed=1)
    assert outcome.success
    assert outcome.safety_event is None


@pytest.mark.parametrize("object_id", ["train-A2", "train-B1"])
def test_turning_the_handle_the_wrong_way_fails_and_trips_on_current(object_id: str) -> None:
    action = _action(object_id)
    wrong = dataclasses.replace(action, params=(-action.params[0], action.params[1]))
    with open_sim_robot(object_id=object_id, seed=0) as robot:
        outcome = run_trial(robot, wrong)
    assert not outcome.success
    event = outcome.safety_event
    assert event is not None
    assert event.value_a is not None
    assert event.joint is not None
    assert abs(event.value_a) > DEFAULT_CURRENT_THRESHOLDS_A[event.joint]


def test_pushing_a_pull_door_fails() -> None:
    action = _action("train-C1")
    push = dataclasses.replace(action, params=tuple(abs(c) for c in action.params))
    with open_sim_robot(object_id="train-C1", seed=0) as robot:
        outcome = run_trial(robot, push)
    assert not outcome.success
    assert outcome.opening < 0.01


def test_pulling_a_latched_door_without_turning_the_lever_fails() -> None:
    action = _action("train-A1")
    no_turn = dataclasses.replace(action, params=(0.0, action.params[1]))
    with open_sim_robot(object_id="train-A1", seed=0) as robot:
        outcome = run_trial(robot, no_turn)
    assert not outcome.success
    assert outcome.opening < 0.01


def test_success_is_read_from_the_leaf_joint_alone() -> None:
    with open_sim_robot(object_id="train-D2", seed=0) as robot:
        assert robot.sim is not None
        world = world_of(robot)
        assert not robot.sim.object_success()
        p.resetJointState(world.obj, LEAF_LINK, 0.2, physicsClientId=world.cid)  # nobody touched it
        assert robot.sim.object_success()
        robot.sim.close_object()
        assert not robot.sim.object_success()


def test_the_same_seed_gives_the_same_trajectory_and_outcome() -> None:
    runs = []
    for _ in range(2):
        with open_sim_robot(object_id="train-C2", seed=3) as robot:
            world = world_of(robot)
            poses: list[tuple[float, ...]] = []

            def record(w=world, out=poses) -> None:  # type: ignore[no-untyped-def]
                out.append((*w.base_pose, w.opening()))

            world.step_hooks.append(record)
            outcome = run_trial(robot, _action("train-C2", 3))
            runs.append((poses, outcome.success, outcome.opening))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("object_id", TEST_OBJECTS)
def test_every_test_object_is_solvable_in_the_action_space(object_id: str) -> None:
    """The expert's privileged choice is one parameter setting in [-1, 1] that opens it."""
    assert expert_trial(object_id, seed=0).success


def test_training_actions_fail_on_the_objects_that_turn_the_other_way() -> None:
    """What the training distribution teaches (levers and knobs turn clockwise) opens neither A1 nor B1."""
    for object_id in ("A1", "B1"):
        action = _action(object_id)
        clockwise = dataclasses.replace(action, params=(abs(action.params[0]), action.params[1]))
        with open_sim_robot(object_id=object_id, seed=0) as robot:
            assert not run_trial(robot, clockwise).success


def _peak_wrist_current(object_id: str, action: SampledAction) -> float:
    """The largest |j6 current| of a trial run with thresholds too high to trip."""
    options = SimRobotOptions(current_thresholds_a=(100.0,) * 6)
    with open_sim_robot(object_id=object_id, seed=0, options=options) as robot:
        world = world_of(robot)
        report = world.on_currents
        assert report is not None
        peak = [0.0]

        def record(stamp_ns: int, amps: tuple[float, ...]) -> None:
            peak[0] = max(peak[0], abs(amps[5]))
            report(stamp_ns, amps)

        world.on_currents = record
        run_trial(robot, action)
    return peak[0]


@pytest.mark.parametrize("object_id", ["B1", "A2"])  # the weakest wrong turn; the stiffest right one
def test_the_wrist_threshold_separates_right_and_wrong_turns_by_a_margin(object_id: str) -> None:
    threshold = DEFAULT_CURRENT_THRESHOLDS_A[5]
    right = _action(object_id)
    wrong = dataclasses.replace(right, params=(-right.params[0], right.params[1]))
    assert _peak_wrist_current(object_id, right) < threshold - 1.0
    assert _peak_wrist_current(object_id, wrong) > threshold + 1.5


@pytest.mark.slow
@pytest.mark.parametrize("object_id", TRAINING_OBJECTS)
def test_the_expert_succeeds_on_95_percent_of_20_seeds(object_id: str) -> None:
    successes = sum(expert_trial(object_id, seed).success for seed in range(20))
    assert successes >= 19


def test_expert_types_follow_the_documented_table() -> None:
    assert _action("train-A1").types == (PrimitiveType.UNLOCK, PrimitiveType.OPEN)
    assert _action("train-B1").types == (PrimitiveType.ROTATE, PrimitiveType.OPEN)
    assert _action("train-C1").types == (PrimitiveType.OPEN, PrimitiveType.OPEN)
    assert _action("train-D1").types == (PrimitiveType.OPEN, PrimitiveType.OPEN)
