"""Expert demonstrations on the training objects, in the agent's episode format (for BC).

Each demo starts like an adaptation trial: the object closed, the base at a perturbed start pose
reached by the odometry reset, I_s captured there; the scripted expert (harness.expert) picks the
action from the object's privileged parameters and the primitives execute it. Only successes are kept.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.adapters import resetter_for_robot
from agent.episodes import Episode, save_episode
from agent.loop.config import PerturbationConfig, start_pose_for
from agent.odometry.config import OdometryConfig
from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from harness.catalogue import get_object
from harness.experiments.simrobot import open_practice_robot
from harness.expert import expert_action, run_trial

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DemoReport:
    object_id: str
    kept: int
    attempts: int
    paths: tuple[Path, ...]


def generate_object_demos(
    object_id: str,
    out_dir: Path,
    *,
    count: int,
    seed: int,
    primitives: PrimitiveConfig | None = None,
    perturbation: PerturbationConfig | None = None,
    max_attempts: int | None = None,
) -> DemoReport:
    """Up to `count` successful expert episodes on `object_id`, written as `<object>-<k>.episode.npz`."""
    cfg = primitives or PrimitiveConfig()
    bounds = perturbation or PerturbationConfig()
    spec = get_object(object_id)
    rng = np.random.default_rng([seed, 0xDE40])
    executor = PrimitiveExecutor(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    attempts = 0
    limit = max_attempts or 2 * count
    with open_practice_robot(object_id, seed) as robot:
        assert robot.sim is not None
        resetter = resetter_for_robot(robot, OdometryConfig())
        nominal = resetter.current_pose()
        while len(paths) < count and attempts < limit:
            if attempts > 0:
                resetter.return_to_start(start_pose_for(attempts, nominal, seed, bounds))
            frame = robot.camera.async_read(2.0)
            action = expert_action(spec, cfg, rng)
            outcome = run_trial(robot, action, executor=executor)
            attempts += 1
            if outcome.success:
                episode = Episode(
                    image_rgb=np.ascontiguousarray(frame.rgb, dtype=np.uint8),
                    image_depth_m=np.ascontiguousarray(frame.depth_m, dtype=np.float32),
                    grasp_offset=action.grasp_offset,
                    types=action.types,
                    params=action.params,
                    object_id=object_id,
                    source="sim-expert",
                    stamp_ns=time.time_ns(),
                    success=True,
                )
                paths.append(save_episode(out_dir / f"{object_id}-{len(paths):02d}", episode))
            robot.sim.close_object()
    log.info("demos on %s: %d kept of %d attempts", object_id, len(paths), attempts)
    return DemoReport(object_id=object_id, kept=len(paths), attempts=attempts, paths=tuple(paths))


def quiet_worker() -> None:
    """Initializer of worker processes: progress comes back through the parent, not INFO logs."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


def _one(job: tuple[str, Path, int, int, PrimitiveConfig | None]) -> DemoReport:
    object_id, out_dir, count, seed, primitives = job
    return generate_object_demos(object_id, out_dir, count=count, seed=seed, primitives=primitives)


def generate_demos(
    objects: Sequence[str],
    out_dir: Path,
    *,
    count: int,
    seed: int,
    primitives: PrimitiveConfig | None = None,
    workers: int = 1,
    on_object: Callable[[DemoReport], None] | None = None,
) -> list[DemoReport]:
    """Demos on every object, `workers` processes at a time; each object is seeded on its own
    (seed, index), so neither the order nor the number of workers changes them."""
    jobs = [(oid, out_dir, count, seed * 1000 + i, primitives) for i, oid in enumerate(objects)]
    reports: list[DemoReport] = []
    if workers > 1:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context, initializer=quiet_worker) as pool:
            for report in pool.map(_one, jobs):
                reports.append(report)
                if on_object is not None:
                    on_object(report)
        return reports
    for job in jobs:
        reports.append(_one(job))
        if on_object is not None:
            on_object(reports[-1])
    return reports
