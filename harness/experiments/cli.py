"""`owmm demo` (what `make demo` runs), `owmm experiment reproduce` (the paper's reproduction) and
`owmm experiment sweep` (a grid of seeds x object sets x options, harness/experiments/sweep.py)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agent.config import load_config
from agent.errors import ConfigError
from harness.catalogue import TEST_OBJECTS, TRAINING_OBJECTS


def register(sub: Any) -> None:
    demo = sub.add_parser(
        "demo", help="BC on the simulated training demos, then 5 x 5 adaptation on the 8 test objects"
    )
    _options(demo, out_default=Path("runs/demo"))
    demo.set_defaults(func=run_reproduce)
    experiment = sub.add_parser("experiment", help="experiments on the simulated world")
    kinds = experiment.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    reproduce = kinds.add_parser("reproduce", help="the paper's reproduction with every knob exposed")
    _options(reproduce, out_default=Path("runs/reproduce"))
    names = "object names, or set:FILE for a set file's (harness/object_sets.py)"
    reproduce.add_argument("--train-objects", nargs="+", default=list(TRAINING_OBJECTS), help=names)
    reproduce.add_argument("--test-objects", nargs="+", default=list(TEST_OBJECTS), help=names)
    reproduce.add_argument("--demos-per-object", type=int, default=10)
    reproduce.add_argument("--iterations", type=int, default=5)
    reproduce.add_argument("--rollouts", type=int, default=5)
    reproduce.set_defaults(func=run_reproduce)
    _sweep_options(kinds)


def _options(parser: argparse.ArgumentParser, *, out_default: Path) -> None:
    parser.add_argument(
        "--out", type=Path, default=out_default, help=f"output folder (default {out_default})"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes (one object each at a time)")
    parser.add_argument("--eval-trials", type=int, default=5, help="evaluation trials per policy (0: none)")
    parser.add_argument(
        "--sampled-eval", action="store_true", help="evaluate with samples, not the mode of the policy"
    )
    parser.add_argument(
        "--fresh", action="store_true", help="delete the output folder first (default: reuse and resume)"
    )


def run_reproduce(args: argparse.Namespace) -> int:
    # Imported here so that `owmm --help` does not load pybullet and torch.
    from harness.experiments.reproduce import ReproductionSettings, reproduce  # noqa: PLC0415
    from harness.object_sets import expand_object_names  # noqa: PLC0415

    settings = ReproductionSettings(
        out_dir=args.out,
        seed=args.seed,
        workers=args.workers,
        eval_trials=args.eval_trials,
        greedy_eval=not args.sampled_eval,
        fresh=args.fresh,
        **({"agent": load_config(args.config)} if args.config is not None else {}),
        **{
            k: expand_object_names(v) if k.endswith("_objects") else v
            for k, v in (
                ("train_objects", getattr(args, "train_objects", None)),
                ("test_objects", getattr(args, "test_objects", None)),
                ("demos_per_object", getattr(args, "demos_per_object", None)),
                ("iterations", getattr(args, "iterations", None)),
                ("rollouts", getattr(args, "rollouts", None)),
            )
            if v is not None
        },
    )
    reproduce(settings)
    return 0


def _seeds(text: str) -> list[int]:
    """`0-7` or `3` or `0,2,5`."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return seeds


def _sweep_options(kinds: Any) -> None:
    sweep = kinds.add_parser(
        "sweep",
        help="a grid of seeds x object sets x options, one cell per Ray task (resumable)",
        description="Each cell (seed, object set, option) runs demos and BC (cached per seed), the "
        "adaptation and a greedy evaluation of each method; a finished cell is never run again.",
    )
    sweep.add_argument("--out", type=Path, required=True, help="the sweep's folder (resumed when it exists)")
    sweep.add_argument("--seeds", type=_seeds, required=True, help="e.g. 0-7 or 0,3,5")
    sweep.add_argument("--object-sets", nargs="+", default=["catalogue"], choices=["catalogue", "openworld"])
    sweep.add_argument(
        "--option",
        action="append",
        default=None,
        metavar="NAME[=FILE.toml]",
        help="an option: NAME alone is the base config (--config); NAME=FILE adds FILE's tables over it,"
        " and its [sweep] table (methods, reward_flip_probability, [sweep.knn]); repeat; the first is the"
        " baseline of the paired comparisons (default: one option 'base')",
    )
    sweep.add_argument(
        "--methods",
        nargs="+",
        default=["bc", "adapted"],
        choices=["bc", "knn_open", "knn_closed", "adapted"],
        help="methods of options whose file names none",
    )
    sweep.add_argument("--backend", choices=["auto", "ray", "pool", "serial"], default="auto")
    sweep.add_argument("--address", default=None, help="join this Ray cluster (e.g. HEAD:6379) instead")
    sweep.add_argument("--workers", type=int, default=2, help="cells at once on the local Ray or pool")
    sweep.add_argument("--confidence", type=float, default=0.95)
    sweep.add_argument("--summary-only", action="store_true", help="summarise the finished cells, run none")
    scale = sweep.add_argument_group("cell size")
    scale.add_argument("--train-per-category", type=int, default=3)
    scale.add_argument("--test-per-category", type=int, default=2)
    scale.add_argument("--max-test-objects", type=int, default=None)
    scale.add_argument("--demos-per-object", type=int, default=10)
    scale.add_argument("--iterations", type=int, default=5)
    scale.add_argument("--rollouts", type=int, default=5)
    scale.add_argument("--eval-trials", type=int, default=5)
    scale.add_argument("--sampled-eval", action="store_true")
    scale.add_argument("--openworld-expert-trials", type=int, default=10)
    scale.add_argument("--openworld-training", choices=["openworld", "catalogue"], default="openworld")
    sweep.set_defaults(func=run_sweep)


def run_sweep(args: argparse.Namespace) -> int:
    from agent.config.loader import load_toml  # noqa: PLC0415
    from harness.experiments.sweep import (  # noqa: PLC0415 (pybullet, torch)
        CellScale,
        grid,
        load_option,
        run_cells,
        summarise_folder,
    )

    base = load_toml(args.config) if args.config is not None else {}
    options = [load_option(o, base=base, methods=args.methods) for o in (args.option or ["base"])]
    try:
        scale = CellScale(
            train_per_category=args.train_per_category,
            test_per_category=args.test_per_category,
            max_test_objects=args.max_test_objects,
            demos_per_object=args.demos_per_object,
            iterations=args.iterations,
            rollouts=args.rollouts,
            eval_trials=args.eval_trials,
            greedy_eval=not args.sampled_eval,
            openworld_expert_trials=args.openworld_expert_trials,
            openworld_training=args.openworld_training,
        )
    except ValueError as err:
        raise ConfigError(f"sweep: {err}") from err
    cells = grid(args.out, seeds=args.seeds, object_sets=args.object_sets, options=options, scale=scale)
    status = 0
    if not args.summary_only:
        run = run_cells(cells, backend=args.backend, address=args.address, workers=args.workers)
        print(
            f"sweep: {run.ran} cells run, {run.reused} reused, {len(run.failed)} failed, "
            f"{run.wall_s:.0f} s on {run.backend}",
            flush=True,
        )
        status = 1 if run.failed else 0
    _, text = summarise_folder(cells, confidence=args.confidence)
    print(text)
    print(f"summary: {args.out / 'summary.txt'}, {args.out / 'summary.json'}, plot {args.out / 'sweep.png'}")
    return status
