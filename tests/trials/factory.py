"""Small valid trial records for tests."""

from __future__ import annotations

import numpy as np

from agent.safety import SafetyEvent
from agent.trials import PhaseTiming, ResetReport, RunManifest, SampledAction, TrialRecord
from agent.types import GraspTarget, Pose2D, PrimitiveType

MANIFEST = RunManifest(
    run_id="run-test",
    object_id="door-a1",
    iterations=2,
    rollouts_per_iteration=2,
    seed=3,
    reward_kind="sim",
    initial_policy_version=0,
    nominal_start_pose=Pose2D(0.0, 0.0, 0.0),
)


def make_record(
    index: int, *, reward: int | None = 1, tripped: bool = False, version: int = 0
) -> TrialRecord:
    rng = np.random.default_rng(index)
    per = MANIFEST.rollouts_per_iteration
    return TrialRecord(
        run_id=MANIFEST.run_id,
        iteration=index // per,
        rollout=index % per,
        trial_index=index,
        object_id=MANIFEST.object_id,
        start_rgb=rng.integers(0, 255, (6, 8, 3), dtype=np.uint8),
        start_depth_m=rng.uniform(0.3, 3.0, (6, 8)).astype(np.float32),
        final_rgb=rng.integers(0, 255, (6, 8, 3), dtype=np.uint8),
        action=SampledAction(
            types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
            grasp_offset=(0.1, -0.2, 0.0),
            params=(0.5, -1.0),
            log_prob_types=-0.25,
            log_prob_params=-1.5,
            policy_version=version,
        ),
        grasp_target=GraspTarget((0.6, 0.0, 0.9), (-1.0, 0.0, 0.0), "privileged"),
        reward=-1 if tripped else reward,
        reward_source="safety" if tripped else "sim",
        reward_reason="test",
        safety_events=(SafetyEvent(10, "joint current over threshold", 2, 7.5, 5.0),) if tripped else (),
        start_pose=Pose2D(0.01 * index, 0.0, 0.0),
        reset=ResetReport(
            goal=Pose2D(0.01 * index, 0.0, 0.0),
            reached=Pose2D(0.01 * index + 0.002, 0.001, 0.01),
            covariance=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-3),
        ),
        next_start_pose=Pose2D(0.01 * (index + 1), 0.02, -0.01),
        started_ns=1_000 * index,
        ended_ns=1_000 * index + 500,
        wall_time_ns=1_700_000_000_000_000_000,
        timings=(PhaseTiming("execute", 0.25), PhaseTiming("reset", 0.1)),
        notes=("a note",),
    )
