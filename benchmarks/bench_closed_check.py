"""The depth's "does it read closed?" (`[adapt] closed_check = "depth"`) against the simulator's joint state.

Run: `.venv/bin/python -m benchmarks closed_check`. For each object and start seed: I_s at the start
pose (the object closed) through the perception pipeline of `harness/experiments/perception.toml` gives
the handle and the reference surface on its normal line; then the leaf (or drawer) is set to each
opening in `OPENINGS_RAD` (`OPENINGS_M`) by the harness, a fresh frame is read from the same pose, and
the check's verdict is counted against the truth (closed below `harness.backend.CLOSED_TOLERANCE`).
Objects: the catalogue's 8 test objects and open-world set 0's 8 (`OWMM_CLOSED_CHECK_OBJECTS` to name
others, comma-separated); seeds `OWMM_CLOSED_CHECK_SEEDS` (default 3: 0, 1, 2).
"""

from __future__ import annotations

import dataclasses
import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import pybullet as p

from agent.adapters import PerceptionGraspTargets, make_grasp_targets
from agent.loop.close_targets import CloseTargets
from agent.loop.config import LoopConfig
from agent.loop.trial import close_plan
from agent.perception.geometry import PerceptionError
from agent.primitives import PrimitiveExecutor
from agent.types import Pose2D
from benchmarks.bench_sim_grasp import perception_config
from harness.backend import CLOSED_TOLERANCE, world_of
from harness.catalogue import TEST_OBJECTS, get_object
from harness.experiments.simrobot import open_practice_robot

OPENINGS_RAD = (0.0, 0.01, 0.03, 0.05, 0.1, 0.3, 0.8)
OPENINGS_M = (0.0, 0.005, 0.01, 0.03, 0.05, 0.1, 0.3)
OPEN_WORLD_SET_0 = tuple(
    f"world:{c}:{s}"
    for c, s in (
        ("A", 1000000), ("A", 1000001), ("B", 1000000), ("B", 1000001),
        ("C", 1000002), ("C", 1000003), ("D", 1000000), ("D", 1000001),
    )
)  # fmt: skip

T = TypeVar("T")


class _Standing:
    """The resetter of a base that does not move here: the start pose is the origin of its frame."""

    def current_pose(self) -> Pose2D:
        return Pose2D(0.0, 0.0, 0.0)


def _unguarded(phase: str, step: Callable[[], T], events: object = None) -> T | None:
    return step()


@dataclass(frozen=True)
class Verdict:
    object_id: str
    category: str
    opening: float
    truly_closed: bool
    reads: str  # "closed", "open" or "unknown" (no surface on the line: the robot would ask)


def measure(object_id: str, seed: int) -> list[Verdict] | str:
    """Every opening's verdict for one object and seed, or why I_s gave no handle."""
    config = perception_config()
    category = get_object(object_id).category
    openings = OPENINGS_M if category == "D" else OPENINGS_RAD
    with open_practice_robot(object_id, seed, visual_odometry=False) as robot:
        world = world_of(robot)
        targets = make_grasp_targets(robot, config)
        assert isinstance(targets, PerceptionGraspTargets)
        PrimitiveExecutor(config.primitives).look(robot)  # as a trial does before I_s
        frame = robot.camera.async_read(config.adapt.frame_timeout_s)
        try:
            target = targets.grasp_target(robot, frame)
        except PerceptionError as err:
            return f"no handle in I_s: {err}"
        checks = CloseTargets(
            robot=robot,
            resetter=_Standing(),  # type: ignore[arg-type]
            grasp_targets=targets,
            guard=_unguarded,
            config=LoopConfig(),
        )
        here = Pose2D(0.0, 0.0, 0.0)
        plan = close_plan(here, target.p_base, (0.0, 0.0, 0.0), target)
        plan = dataclasses.replace(plan, closed_front_m=checks.front_on_normal(plan, frame, here))
        out = []
        for opening in openings:
            p.resetJointState(
                world.obj, world.leaf_link, world._leaf_zero + opening, 0.0, physicsClientId=world.cid
            )
            reads = checks.reads_closed(plan, [])
            out.append(
                Verdict(
                    object_id,
                    category,
                    opening,
                    truly_closed=world.opening() < CLOSED_TOLERANCE,
                    reads="unknown" if reads is None else ("closed" if reads else "open"),
                )
            )
        return out


def main() -> None:
    named = os.environ.get("OWMM_CLOSED_CHECK_OBJECTS", "")
    objects = tuple(n for n in named.split(",") if n) or (*TEST_OBJECTS, *OPEN_WORLD_SET_0)
    seeds = range(int(os.environ.get("OWMM_CLOSED_CHECK_SEEDS", "3")))
    tally: Counter[tuple[str, float, bool, str]] = Counter()
    refused = 0
    for object_id in objects:
        for seed in seeds:
            got = measure(object_id, seed)
            if isinstance(got, str):
                refused += 1
                print(f"{object_id} seed {seed}: {got}")
                continue
            for v in got:
                tally[(v.category, v.opening, v.truly_closed, v.reads)] += 1
    print(f"{len(objects)} objects x {len(seeds)} seeds; {refused} start frames without a handle (skipped)")
    print("category opening truth: read closed / read open / no surface (asks)")
    keys = sorted({(c, o, t) for c, o, t, _ in tally})
    for c, o, t in keys:
        counts = [tally[(c, o, t, r)] for r in ("closed", "open", "unknown")]
        unit = "m" if c == "D" else "rad"
        truth = "closed" if t else "open  "
        print(f"  {c} {o:5.3f} {unit:3} {truth}: {counts[0]:3d} / {counts[1]:3d} / {counts[2]:3d}")
    wrong_closed = sum(n for (c, o, t, r), n in tally.items() if not t and r == "closed")
    wrong_open = sum(n for (c, o, t, r), n in tally.items() if t and r == "open")
    opened = sum(n for (c, o, t, r), n in tally.items() if not t)
    shut = sum(n for (c, o, t, r), n in tally.items() if t)
    print(f"open read closed (the harmful error): {wrong_closed}/{opened}")
    print(f"closed read open: {wrong_open}/{shut}")


if __name__ == "__main__":
    main()
