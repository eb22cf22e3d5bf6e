"""Expert demonstrations in the episode format: `{I_s, g, C_1..N, c_1..N}` per successful trial."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agent.episodes import Episode, save_episode
from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from agent.storage import name_part
from harness.backend import open_sim_robot
from harness.catalogue import CATALOGUE_VERSION, get_object
from harness.expert import expert_action, run_trial

log = logging.getLogger(__name__)

Progress = Callable[[int, int, str, bool], None]


def write_expert_demos(
    out: Path,
    *,
    objects: tuple[str, ...],
    per_object: int = 10,
    seed: int = 0,
    keep_failures: bool = False,
    config: PrimitiveConfig | None = None,
    progress: Progress | None = None,
) -> list[Path]:
    """Run the expert until `per_object` successful demos per object (at most 3x as many tries) and
    save each with its start image; returns the files written."""
    cfg = config or PrimitiveConfig()
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    total = per_object * len(objects)
    done = 0
    for object_id in objects:
        spec = get_object(object_id)
        kept = 0
        for attempt in range(3 * per_object):
            if kept >= per_object:
                break
            trial_seed = seed * 100_003 + attempt
            with open_sim_robot(object_id=object_id, seed=trial_seed) as robot:
                executor = PrimitiveExecutor(cfg)
                executor.look(robot)  # the hook where a trial's I_s has it
                frame = robot.camera.read()  # I_s, before the base moves
                action = expert_action(spec, cfg, np.random.default_rng(trial_seed))
                outcome = run_trial(robot, action, executor=executor)
            if outcome.success or keep_failures:
                episode = Episode(
                    image_rgb=frame.rgb,
                    image_depth_m=frame.depth_m,
                    grasp_offset=action.grasp_offset,
                    types=action.types,
                    params=action.params,
                    object_id=object_id,
                    source="sim-expert",
                    stamp_ns=time.time_ns(),
                    success=outcome.success,
                    extra=(
                        ("catalogue_version", str(CATALOGUE_VERSION)),
                        ("grasp_target", "privileged"),
                        ("seed", str(trial_seed)),
                    ),
                )
                written.append(save_episode(out / f"{name_part(object_id)}-{kept:02d}", episode))
                kept += 1
                done += 1
                if progress is not None:
                    progress(done, total, object_id, outcome.success)
        if kept < per_object:
            log.warning("%s: only %d of %d demos succeeded", object_id, kept, per_object)
    return written
