"""The close routine measured: one trial of the scripted expert through the agent's own trial function
(`agent.loop.trial.TrialSteps`: perceive, execute, release, reset, reward, close), on a fresh world.

`benchmarks/bench_close.py` runs it over categories, objects and seeds; a test runs it on a few.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from agent.adapters import make_grasp_targets, resetter_for_robot
from agent.camera.interface import RGBDFrame
from agent.config import AgentConfig
from agent.loop.trial import NotRun, TrialSteps
from agent.primitives.executor import PrimitiveExecutor
from agent.rewards.oracle import SimOracleRewardSource
from agent.trials.record import PhaseTiming, SampledAction
from harness.backend import world_of
from harness.catalogue import get_object
from harness.experiments.simrobot import open_practice_robot
from harness.expert import expert_action


@dataclass(frozen=True, kw_only=True)
class CloseTrial:
    """One expert trial and its close. `method` is None when no close ran (the trial did not open the
    object and did not trip), or when the trial could not run (`failure`)."""

    object_id: str
    category: str
    seed: int
    reward: int | None
    opening: float  # rad or m, when the reward was given
    method: str | None
    closed_after: bool  # the object read closed after the close (joint state)
    close_s: float  # simulated seconds the close took
    close_trips: int
    detail: str
    failure: str | None = None


def close_after_expert(object_id: str, seed: int, config: AgentConfig) -> CloseTrial:
    """Open `object_id` with the expert's action on a fresh world seeded by `seed`, and close it the
    way the agent does after every trial (`config.adapt.close_routine`)."""
    spec = get_object(object_id)
    adapt = replace(config.adapt, seed=seed, iterations=1, rollouts_per_iteration=1)
    with open_practice_robot(object_id, seed) as robot:
        assert robot.sim is not None
        world = world_of(robot)
        resetter = resetter_for_robot(robot, config.odometry)
        opening_at_reward: list[float] = []

        class _Oracle(SimOracleRewardSource):
            def _get_reward(self, request):  # type: ignore[no-untyped-def]
                if request.question == "opened":
                    opening_at_reward.append(world.opening())
                return super()._get_reward(request)

        with _Oracle(robot.sim) as reward:
            steps = TrialSteps(
                robot=robot,
                executor=PrimitiveExecutor(config.primitives),
                resetter=resetter,
                grasp_targets=make_grasp_targets(robot, config),
                reward_source=reward,
                object_id=object_id,
                config=adapt,
            )
            rng = np.random.default_rng([seed, 0xC105E])

            def expert(_: RGBDFrame) -> SampledAction:
                return expert_action(spec, config.primitives, rng)

            timings: list[PhaseTiming] = []
            ran = steps.run(
                index=0, start_pose=resetter.current_pose(), notes=[], timings=timings, sample=expert
            )
        if isinstance(ran, NotRun):
            return CloseTrial(
                object_id=object_id,
                category=spec.category,
                seed=seed,
                reward=None,
                opening=0.0,
                method=None,
                closed_after=robot.sim.object_closed(),
                close_s=0.0,
                close_trips=0,
                detail="",
                failure=f"{ran.kind}: {ran.reason}",
            )
        close = ran.close
        return CloseTrial(
            object_id=object_id,
            category=spec.category,
            seed=seed,
            reward=ran.outcome.value,
            opening=opening_at_reward[0] if opening_at_reward else 0.0,
            method=None if close is None else close.method,
            closed_after=robot.sim.object_closed(),
            close_s=0.0 if close is None else close.duration_s,
            close_trips=0 if close is None else len(close.safety_events),
            detail="" if close is None else close.detail,
        )
