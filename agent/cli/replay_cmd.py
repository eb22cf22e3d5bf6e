"""`owmm replay BAG`: re-make one recorded trial's decisions offline, with no devices, and say where they
differ from what was recorded (docs/recorder.md). Exit 0: every replayable decision is the same;
1: at least one differs; 2: the bag, run folder or config cannot be read."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

EXIT_DIFFERS = 1


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "replay", help="re-run a recorded trial's decisions from its bag and compare"
    )
    parser.add_argument("bag", type=Path, help="the trial's bag folder (<run dir>/bags/<run_id>-trial-N)")
    parser.add_argument("--run-dir", type=Path, help="the run folder (default: the bag's, or the one above)")
    parser.add_argument(
        "--thresholds", type=Path, help="current thresholds file, for a bag that does not name them"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agent.config import load_config  # noqa: PLC0415 (`owmm --help` stays light)
    from agent.recorder.replay_run import replay_bag  # noqa: PLC0415

    report = replay_bag(
        args.bag, load_config(args.config), run_dir=args.run_dir, thresholds_path=args.thresholds
    )
    print(f"replay of {report.bag} (run folder {report.run_dir or 'not found'})")
    for note in report.notes:
        print(f"note: {note}")
    for d in report.decisions:
        print(f"{d.verdict.upper():<15} {d.name}")
        print(f"{'':<15} recorded {d.recorded}")
        if d.verdict == "not replayable":
            print(f"{'':<15} why      {d.why}")
        else:
            print(f"{'':<15} replayed {d.replayed}")
    counts = {v: sum(d.verdict == v for d in report.decisions) for v in ("same", "differs", "not replayable")}
    print(", ".join(f"{n} {v}" for v, n in counts.items()))
    return EXIT_DIFFERS if report.differs else 0
