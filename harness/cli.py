"""Harness commands: `owmm sim show` (a picture of one trial) and `owmm demos --sim` (expert demos).

Registered through the `owmm.commands` entry point (`harness.cli:register`). The simulator is imported
only when a command runs, so `owmm --help` stays quick and quiet (pybullet prints on import).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

from agent.errors import ConfigError
from agent.primitives import PrimitiveConfig
from harness.catalogue import CATALOGUE, TRAINING_OBJECTS, get_object

log = logging.getLogger(__name__)


def register(sub: Any) -> None:
    sim = sub.add_parser("sim", help="the simulated world: pictures of trials")
    kinds = sim.add_subparsers(dest="sim_command", metavar="SIMCOMMAND", required=True)
    show = kinds.add_parser("show", help="run one expert trial and save a picture of it (and a GIF)")
    show.add_argument(
        "--object",
        required=True,
        help=f"catalogue object, one of {sorted(CATALOGUE)}, or partnet:DIR[:LINK]",
    )
    show.add_argument("--out", type=Path, required=True, help="PNG to write")
    show.add_argument("--seed", type=int, default=0)
    show.add_argument("--gif", action="store_true", help="also write a short animation beside the PNG")
    show.add_argument(
        "--params",
        type=float,
        nargs="+",
        default=None,
        help="override the expert's primitive parameters c_1..c_N (each in [-1, 1])",
    )
    show.set_defaults(func=_show)

    expert = kinds.add_parser("expert", help="the scripted expert's success rate per object")
    expert.add_argument("--objects", nargs="+", default=list(TRAINING_OBJECTS))
    expert.add_argument("--seeds", type=int, default=20)
    expert.set_defaults(func=_expert)

    world = kinds.add_parser(
        "openworld", help="an open-world object set (harness/openworld.py), each object checked by the expert"
    )
    world.add_argument("--seed", type=int, required=True, help="the set's seed")
    world.add_argument("--per-category", type=int, default=2)
    world.add_argument("--expert-trials", type=int, default=10)
    world.add_argument(
        "--training", action="store_true", help="a training set (demonstrations), from the training seeds"
    )
    world.set_defaults(func=_openworld)

    # `owmm demos` is the agent's (`owmm demos record`, teleoperation); the expert's demos extend it.
    demos = sub.choices.get("demos") or sub.add_parser("demos", help="demonstrations")
    demos.add_argument("--sim", action="store_true", help="write the simulated expert's demonstrations")
    demos.add_argument("--out", type=Path, help="folder for the .episode.npz files (with --sim)")
    demos.add_argument("--per-object", type=int, default=10)
    demos.add_argument("--objects", nargs="+", default=list(TRAINING_OBJECTS))
    demos.add_argument("--seed", type=int, default=0)
    demos.add_argument("--keep-failures", action="store_true", help="also save unsuccessful demos")
    demos.set_defaults(func=_demos)


def _show(args: argparse.Namespace) -> int:
    try:
        get_object(args.object)
    except KeyError as err:
        raise ConfigError(str(err)) from err
    if args.params is not None and not all(-1.0 <= c <= 1.0 for c in args.params):
        raise ConfigError(f"--params {args.params}: every value must be in [-1, 1]")
    start = time.perf_counter()
    from harness.pictures import render_trial  # noqa: PLC0415 (lazy: pybullet)

    summary = render_trial(
        args.object,
        seed=args.seed,
        png=args.out,
        gif=args.out.with_suffix(".gif") if args.gif else None,
        params=tuple(args.params) if args.params is not None else None,
    )
    log.info("%s (%.1f s)", summary, time.perf_counter() - start)
    print(summary)
    return 0


def _expert(args: argparse.Namespace) -> int:
    from harness.expert import expert_outcome  # noqa: PLC0415 (lazy: pybullet)

    total = 0
    for object_id in args.objects:
        try:
            get_object(object_id)
        except KeyError as err:
            raise ConfigError(str(err)) from err
        outcomes = [expert_outcome(object_id, seed) for seed in range(args.seeds)]
        wins = sum(o.success for o in outcomes)
        trips = sum(o.safety_event is not None for o in outcomes)
        total += wins
        print(f"{object_id}: {wins}/{args.seeds} opened, {trips} safety trips", flush=True)
    print(f"all: {total}/{args.seeds * len(args.objects)}")
    return 0


def _openworld(args: argparse.Namespace) -> int:
    """The set's names on stdout (for `--test-objects $(...)`), every candidate on stderr."""
    from harness.openworld import open_world_set, summary_lines  # noqa: PLC0415 (lazy: pybullet)

    world = open_world_set(
        args.seed, per_category=args.per_category, expert_trials=args.expert_trials, training=args.training
    )
    for line in summary_lines(world):
        print(line, file=sys.stderr)
    print(" ".join(world.names))
    return 0


def _demos(args: argparse.Namespace) -> int:
    if not args.sim or args.out is None:
        raise ConfigError("owmm demos: --sim --out DIR for the expert's demonstrations, or `record`")
    for object_id in args.objects:
        try:
            get_object(object_id)
        except KeyError as err:
            raise ConfigError(str(err)) from err
    from harness.demos import write_expert_demos  # noqa: PLC0415 (lazy: pybullet)

    written = write_expert_demos(
        args.out,
        objects=tuple(args.objects),
        per_object=args.per_object,
        seed=args.seed,
        keep_failures=args.keep_failures,
        config=PrimitiveConfig(),
        progress=lambda i, n, oid, ok: print(f"demo {i}/{n} {oid}: {'ok' if ok else 'failed'}", flush=True),
    )
    print(f"wrote {len(written)} episodes to {args.out}")
    return 0 if written else 1


__all__ = ["register"]
