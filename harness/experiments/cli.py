"""`owmm demo` (what `make demo` runs) and `owmm experiment reproduce`: the paper's reproduction."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agent.config import load_config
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
    reproduce.add_argument("--train-objects", nargs="+", default=list(TRAINING_OBJECTS))
    reproduce.add_argument("--test-objects", nargs="+", default=list(TEST_OBJECTS))
    reproduce.add_argument("--demos-per-object", type=int, default=10)
    reproduce.add_argument("--iterations", type=int, default=5)
    reproduce.add_argument("--rollouts", type=int, default=5)
    reproduce.set_defaults(func=run_reproduce)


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

    settings = ReproductionSettings(
        out_dir=args.out,
        seed=args.seed,
        workers=args.workers,
        eval_trials=args.eval_trials,
        greedy_eval=not args.sampled_eval,
        fresh=args.fresh,
        **({"agent": load_config(args.config)} if args.config is not None else {}),
        **{
            k: tuple(v) if isinstance(v, list) else v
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
