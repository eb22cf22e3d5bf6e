"""A safety trip mid-trial in the simulator, through the real wiring: -1, arm and base stopped, reset,
and the loop goes on to the next trial."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agent.adapters import build_adaptation_loop
from agent.config import AgentConfig
from agent.loop import LoopConfig, PrivilegedGraspTargets
from agent.primitives import PrimitiveConfig
from agent.rewards.oracle import SimOracleRewardSource
from agent.trials import TrialStore
from harness.catalogue import get_object
from harness.experiments.simrobot import open_practice_robot
from harness.expert import expert_action
from tests.loop.fakes import ScriptedPolicy

pytestmark = pytest.mark.sim


def test_a_wrong_turn_trips_gets_minus_one_stops_everything_resets_and_the_loop_goes_on(
    tmp_path: Path,
) -> None:
    spec = get_object("A1")  # the lever turns counter-clockwise
    right = expert_action(spec, PrimitiveConfig(), np.random.default_rng(0))
    wrong = dataclasses.replace(right, params=(-right.params[0], right.params[1]))
    policy = ScriptedPolicy([wrong, right])
    config = AgentConfig(adapt=LoopConfig(iterations=1, rollouts_per_iteration=2, seed=3))
    stops_ns: list[int] = []
    with open_practice_robot("A1", seed=3) as robot:
        assert robot.sim is not None
        original_stop_all = robot.stop_all

        def recording_stop_all() -> None:
            original_stop_all()
            stops_ns.append(robot.clock.now_ns())

        robot.stop_all = recording_stop_all  # type: ignore[method-assign]
        with SimOracleRewardSource(robot.sim) as reward:
            loop = build_adaptation_loop(
                robot,
                config=config,
                object_id="A1",
                run_dir=tmp_path / "run",
                policy=policy,  # type: ignore[arg-type]
                reward_source=reward,
                grasp_targets=PrivilegedGraspTargets(),
            )
            summary = loop.run()
        assert not robot.safety.tripped  # cleared so the robot could be reset
    store = TrialStore.open_existing(tmp_path / "run")
    tripped, after = store.load_trial(0), store.load_trial(1)
    assert tripped.safety_events, "the wrong turn must trip on current"
    assert (tripped.reward, tripped.reward_source) == (-1, "safety")
    trip_ns = tripped.safety_events[0].stamp_ns
    assert any(trip_ns <= t <= trip_ns + 50_000_000 for t in stops_ns)  # arm and base stopped at once
    assert tripped.reset is not None
    assert tripped.reset.ok
    assert not after.safety_events
    assert after.reward == 1  # the loop went on, and the right turn opens the door
    assert summary.trials == 2
    assert summary.policy_version == 1
