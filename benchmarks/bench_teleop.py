"""Operator effort of teleoperated demonstrations, in the simulator, with a scripted operator.

One demonstration per training object through `owmm demos record`'s recorder (agent.teleop.session)
on the simulated robot, driven by the scripted operator's recorded gamepad stream (harness.teleop: the
expert's action keyed in with the recorder's own steps). Every third object the operator redoes the
first primitive once (previewed at half its value), every third the grasp (half the offset): a redo
costs a release, a return to start, a close and a replay. Figures: time per saved demonstration on the
simulated clock (the robot's motion only: a scripted operator takes no time to think), commands
(presses that mean something), previews, redo rate, and whether the simulator's oracle agrees with
the operator's "opened". The episodes are kept in --out (default: a temporary folder).

    python -m benchmarks.bench_teleop [--out DIR] [--objects ID ...] [--no-redos]

On the 12 training objects (desk, 2 cores): 12 of 12 saved, the oracle agreeing on all; 27.0 s
simulated per saved demo (12.8 to 61.9), 24.0 commands (16 to 36), redo rate 8/44 = 0.18; 75 s wall.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from agent.teleop.session import DemoAttempt
from harness.catalogue import TRAINING_OBJECTS
from harness.teleop import record_scripted


def redo_for(index: int) -> int | None:
    """Which step the scripted operator redoes on the `index`-th object: none, the first primitive,
    the grasp, in turn."""
    return (None, 1, 0)[index % 3]


def run(out: Path, objects: tuple[str, ...], *, redos: bool = True, seed: int = 0) -> list[DemoAttempt]:
    attempts: list[DemoAttempt] = []
    for k, object_id in enumerate(objects):
        redo = redo_for(k) if redos else None
        got = record_scripted(object_id, out, seed=seed, redo_step=redo)
        for a in got:
            print(
                f"  {object_id:<9} redo {'-' if redo is None else redo}: {a.outcome:<10}"
                f" {a.duration_s:5.1f} s sim,"
                f" {a.commands:3d} commands, {a.previews} previews, {a.redos} redos,"
                f" sim oracle opened {a.sim_opened}",
                flush=True,
            )
        attempts += got
    return attempts


def summarise(attempts: list[DemoAttempt]) -> str:
    saved = [a for a in attempts if a.outcome == "saved"]
    previews = sum(a.previews for a in attempts)
    redos = sum(a.redos for a in attempts)
    agree = sum(a.sim_opened is True for a in saved)
    lines = [
        f"{len(saved)} of {len(attempts)} demonstrations saved; oracle agrees on {agree} of {len(saved)}"
    ]
    if saved:
        lines.append(
            f"per saved demo: {statistics.mean(a.duration_s for a in saved):.1f} s simulated"
            f" (min {min(a.duration_s for a in saved):.1f}, max {max(a.duration_s for a in saved):.1f}),"
            f" {statistics.mean(a.commands for a in saved):.1f} commands"
            f" (min {min(a.commands for a in saved)}, max {max(a.commands for a in saved)})"
        )
    lines.append(f"redo rate {redos}/{previews} previews = {redos / previews if previews else 0.0:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--objects", nargs="+", default=list(TRAINING_OBJECTS))
    parser.add_argument("--no-redos", action="store_true")
    args = parser.parse_args([] if argv is None else argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="owmm-bench-teleop-"))
    began = time.perf_counter()
    try:
        attempts = run(out, tuple(args.objects), redos=not args.no_redos)
        print(summarise(attempts))
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)
    print(f"wall {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
