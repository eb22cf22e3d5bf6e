"""A whole adaptation run on the fakes, in its own process, that can hang at a chosen point so a test
can `kill -9` it there: `python -m tests.loop.crash_runner RUN_DIR [--block-execute N] ...`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from tests.loop.fakes import Rig, World

ITERATIONS = 3
ROLLOUTS = 3


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--block-execute", type=int, default=None, help="hang in this process's Nth execute")
    parser.add_argument("--block-update", type=int, default=None, help="hang updating from this version")
    parser.add_argument("--block-after-save", type=int, default=None, help="hang after saving this version")
    parser.add_argument("--block-close", type=int, default=None, help="hang in this process's Nth close")
    parser.add_argument("--update-batch", choices=("iteration", "run", "successes"), default="iteration")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    # The door outlives the process, as a real one outlives a crash of the agent.
    world = World(state_file=args.run_dir.parent / f"{args.run_dir.name}.door.json")
    rig = Rig(
        args.run_dir,
        iterations=ITERATIONS,
        rollouts=ROLLOUTS,
        seed=11,
        world=world,
        update_batch=args.update_batch,
    )
    rig.executor.block_on_call = args.block_execute
    rig.executor.block_on_close = args.block_close
    rig.policy.block_update = args.block_update
    rig.policy.block_after_save = args.block_after_save
    summary = rig.loop.run()
    rig.robot.close()
    print("DONE " + json.dumps({"trials": summary.trials, "version": summary.policy_version}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
