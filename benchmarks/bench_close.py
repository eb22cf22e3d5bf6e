"""The scripted close after the expert's openings, per category: how many of the successes it closed
with no human, its median time, and its safety trips.

Written down before it ran (issue 21): the 8 catalogue test objects and 12 objects the catalogue never
held (`gen:A:1001` .. `gen:D:1003`, push doors and left hinges included), seeds 0 .. 4 each: 100 expert
trials through the agent's trial function with the `make demo` config (perception grasp targets,
harness/experiments/perception.toml). Every trial that ran is reported, none dropped.

`OWMM_CLOSE_SEEDS` sets the seeds per object (default 5), `OWMM_CLOSE_CONFIG` the config file,
`OWMM_CLOSE_OBJECTS` a comma-separated object list instead of the 20.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

from agent.config import load_config
from harness.catalogue import TEST_OBJECTS
from harness.experiments.closes import CloseTrial, close_after_expert

ROOT = Path(__file__).resolve().parents[1]
FRESH = tuple(f"gen:{c}:{seed}" for c in "ABCD" for seed in (1001, 1002, 1003))


def summarise(trials: Sequence[CloseTrial]) -> str:
    lines = [
        "category  trials  opened  closed by script  by operator  still open  median close s  close trips"
    ]
    for category in ["A", "B", "C", "D", "all"]:
        group = [t for t in trials if category in ("all", t.category)]
        opened = [t for t in group if t.reward == 1]
        scripted = [t for t in opened if t.method == "scripted"]
        operator = [t for t in opened if t.method == "operator"]
        still_open = [t for t in group if not t.closed_after]
        times = [t.close_s for t in opened if t.method is not None]
        median = f"{statistics.median(times):.1f}" if times else "-"
        rate = f"{len(scripted)}/{len(opened)}" + (
            f" ({100 * len(scripted) / len(opened):.0f} %)" if opened else ""
        )
        lines.append(
            f"{category:<8}  {len(group):>6}  {len(opened):>6}  {rate:>16}  {len(operator):>11}"
            f"  {len(still_open):>10}  {median:>13}  {sum(t.close_trips for t in group):>11}"
        )
    return "\n".join(lines)


def main() -> None:
    seeds = int(os.environ.get("OWMM_CLOSE_SEEDS", "5"))
    config_path = Path(os.environ.get("OWMM_CLOSE_CONFIG", str(ROOT / "harness/experiments/perception.toml")))
    named = os.environ.get("OWMM_CLOSE_OBJECTS")
    objects = tuple(named.split(",")) if named else (*TEST_OBJECTS, *FRESH)
    config = load_config(config_path)
    print(f"close after the expert's opening: {len(objects)} objects x {seeds} seeds, config {config_path}")
    print(f"close_routine = {config.adapt.close_routine!r}, grasp targets from {config.grasp.source}")
    trials: list[CloseTrial] = []
    began = time.perf_counter()
    for object_id in objects:
        for seed in range(seeds):
            t = close_after_expert(object_id, seed, config)
            trials.append(t)
            print(
                f"  {object_id:<12} seed {seed}: reward {t.reward}, opening {t.opening:.2f},"
                f" close {t.method or '-'} in {t.close_s:.1f} s, trips {t.close_trips},"
                f" closed {t.closed_after}{', ' + t.detail if t.detail else ''}"
                f"{', FAILED ' + t.failure if t.failure else ''}",
                flush=True,
            )
    print(summarise(trials))
    print(f"wall {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
