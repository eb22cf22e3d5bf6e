"""BC from teleoperated demonstrations beside BC from the expert's, on the held-out test objects (sim).

Not a `bench_` module (`make bench` does not run it: BC three times takes a quarter of an hour on two
cores). Steps, each reused from `--work` when already there:
1. the expert's demos (`owmm demos --sim`, 10 per training object, seed 0);
2. 12 teleoperated demos, one per training object, recorded through `owmm demos record`'s recorder by
   the scripted operator's gamepad stream (benchmarks.bench_teleop, redoing a step on 8 of them);
3. `owmm train-bc` on the teleop demos alone, on teleop + expert, and on the expert's alone;
4. `owmm eval --greedy` of each BC policy on every test object (`--trials` each, the default config:
   the simulator's privileged grasp targets, the sim oracle reward, the same seeds for every policy).

    python -m benchmarks.teleop_bc --work runs/teleop-bc [--trials 5] [--objects A1 B1 ...]

From scratch on the desk's 2 cores, 618 s: teleop alone 20/40 opened (C, D 5/5 each; A, B 0/5),
teleop + expert 25/40, expert alone 25/40 (docs/teleop.md has the table per object).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from agent.cli import main as owmm
from agent.episodes import iter_episodes
from benchmarks.bench_teleop import run as record_teleop
from benchmarks.bench_teleop import summarise
from harness.catalogue import TEST_OBJECTS, TRAINING_OBJECTS

POLICIES = ("teleop", "teleop+expert", "expert")


def _checkpoint(folder: Path) -> Path:
    return folder / "checkpoints" / "policy-v00000.pt"


def _run(argv: list[str]) -> None:
    status = owmm(argv)
    if status != 0:
        raise RuntimeError(f"owmm {' '.join(argv)} exited {status}")


def prepare(work: Path) -> dict[str, Path]:
    expert, teleop = work / "expert", work / "teleop"
    if not expert.is_dir() or not list(iter_episodes(expert)):
        _run(["demos", "--sim", "--out", str(expert), "--per-object", "10", "--seed", "0"])
    if not teleop.is_dir() or len(list(iter_episodes(teleop))) < len(TRAINING_OBJECTS):
        print(summarise(record_teleop(teleop, TRAINING_OBJECTS)), flush=True)
    sources = {"teleop": [teleop], "teleop+expert": [expert, teleop], "expert": [expert]}
    folders = {"teleop": work / "bc-teleop", "teleop+expert": work / "bc-mixed", "expert": work / "bc-expert"}
    for name in POLICIES:
        if not _checkpoint(folders[name]).exists():
            _run(
                [
                    "train-bc",
                    *[a for d in sources[name] for a in ("--demos", str(d))],
                    "--out",
                    str(folders[name]),
                ]
            )
    return {name: _checkpoint(folders[name]) for name in POLICIES}


def evaluate(
    work: Path, checkpoints: dict[str, Path], objects: tuple[str, ...], trials: int
) -> dict[str, dict[str, tuple[int, int, int]]]:
    """(opened, rewarded, safety trips) per policy and object."""
    table: dict[str, dict[str, tuple[int, int, int]]] = {}
    for name, checkpoint in checkpoints.items():
        table[name] = {}
        for object_id in objects:
            out = work / "eval" / f"{name}-{object_id}-{trials}.json"
            if not out.exists():
                _run(["eval", "--object", object_id, "--checkpoint", str(checkpoint), "--trials", str(trials),
                      "--greedy", "--out", str(out)])  # fmt: skip
            body = json.loads(out.read_text())
            rewarded = [t for t in body["trials"] if t["reward"] is not None]
            table[name][object_id] = (
                sum(t["reward"] == 1 for t in rewarded),
                len(rewarded),
                sum(t["safety"] is not None for t in body["trials"]),
            )
    return table


def format_table(table: dict[str, dict[str, tuple[int, int, int]]], objects: tuple[str, ...]) -> str:
    lines = ["object   " + "".join(f"{name:>16}" for name in table)]
    for object_id in objects:
        cells = "".join(f"{f'{o}/{n} ({t} trips)':>16}" for o, n, t in (table[p][object_id] for p in table))
        lines.append(f"{object_id:<9}{cells}")
    totals = []
    for per_object in table.values():
        opened = sum(v[0] for v in per_object.values())
        rewarded = sum(v[1] for v in per_object.values())
        totals.append(f"{f'{opened}/{rewarded} ({100 * opened / rewarded if rewarded else 0:.0f} %)':>16}")
    lines.append(f"{'all':<9}{''.join(totals)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=Path("runs/teleop-bc"))
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--objects", nargs="+", default=list(TEST_OBJECTS))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    began = time.perf_counter()
    checkpoints = prepare(args.work)
    table = evaluate(args.work, checkpoints, tuple(args.objects), args.trials)
    print(f"BC, greedy, {args.trials} trials per test object (opened / rewarded, safety trips):")
    print(format_table(table, tuple(args.objects)))
    print(f"wall {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
