"""Figures for the trial store and the loop's own overhead: how long committing a trial durably takes
(640 x 480 RGB-D, fsync'd), reading it back, resuming a 25-trial run, and a trial of the loop on fakes."""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from agent.trials import PhaseTiming, ResetReport, RunManifest, SampledAction, TrialRecord, TrialStore
from agent.types import GraspTarget, Pose2D, PrimitiveType


def _record(index: int, manifest: RunManifest, rng: np.random.Generator) -> TrialRecord:
    # Camera-like content (smooth gradients plus noise) so PNG sizes are realistic, not best case.
    ramp = np.linspace(0, 200, 640, dtype=np.float32)[None, :, None]
    rgb = np.clip(ramp + rng.normal(0, 6, (480, 640, 3)), 0, 255).astype(np.uint8)
    return TrialRecord(
        run_id=manifest.run_id,
        iteration=index // manifest.rollouts_per_iteration,
        rollout=index % manifest.rollouts_per_iteration,
        trial_index=index,
        object_id=manifest.object_id,
        start_rgb=rgb,
        start_depth_m=rng.uniform(0.3, 3.0, (480, 640)).astype(np.float32),
        final_rgb=rgb[::-1].copy(),
        action=SampledAction(
            types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
            grasp_offset=(0.1, 0.0, -0.1),
            params=(0.5, 0.7),
            log_prob_types=-0.3,
            log_prob_params=-2.0,
            policy_version=index // manifest.rollouts_per_iteration,
        ),
        grasp_target=GraspTarget((0.6, 0.0, 0.9), (-1.0, 0.0, 0.0), "privileged"),
        reward=1,
        reward_source="sim",
        reward_reason="bench",
        safety_events=(),
        start_pose=Pose2D(0.0, 0.0, 0.0),
        reset=ResetReport(goal=Pose2D(0.0, 0.0, 0.0), reached=Pose2D(0.01, 0.0, 0.0)),
        next_start_pose=Pose2D(0.0, 0.0, 0.0),
        started_ns=0,
        ended_ns=1,
        wall_time_ns=time.time_ns(),
        timings=(PhaseTiming("execute", 1.0),),
    )


def main() -> None:
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        manifest = RunManifest(
            run_id="bench",
            object_id="door",
            iterations=1,  # one iteration of 25, so recover() sees a consistent run with no updates
            rollouts_per_iteration=25,
            seed=0,
            reward_kind="sim",
            initial_policy_version=0,
            nominal_start_pose=Pose2D(0.0, 0.0, 0.0),
        )
        store = TrialStore.create(Path(tmp) / "bench", manifest)
        records = [_record(i, manifest, rng) for i in range(manifest.total_trials)]
        writes, states = [], []
        for record in records:
            t0 = time.perf_counter()
            store.write_trial(record)
            t1 = time.perf_counter()
            store.write_state(replace(store.read_state(), trials_done=record.trial_index + 1))
            states.append(time.perf_counter() - t1)
            writes.append(t1 - t0)
        reads = []
        for i in range(manifest.total_trials):
            t0 = time.perf_counter()
            store.load_trial(i)
            reads.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        store.recover()
        recover_s = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in store.trial_dir(0).iterdir())
    print(f"trial commit (640x480 RGB-D, fsync'd): median {1e3 * statistics.median(writes):.1f} ms, "
          f"max {1e3 * max(writes):.1f} ms")  # fmt: skip
    print(f"state commit: median {1e3 * statistics.median(states):.2f} ms")
    print(f"trial load + checksum verify: median {1e3 * statistics.median(reads):.1f} ms")
    print(f"recover() over 25 committed trials: {1e3 * recover_s:.1f} ms")
    print(f"one trial folder on disk: {size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
