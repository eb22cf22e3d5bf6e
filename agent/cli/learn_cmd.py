"""`owmm train-bc`, `owmm adapt`, `owmm eval`: behaviour cloning, practice on one object, evaluation.

A thin shell over `agent.policy.trainer`, `agent.adapters` and `agent.loop`. `open_robot` is the one
place that opens a robot backend: one `RobotRequest` (the object, the seed and `--hardware-config`)
to whichever `owmm.robots` entry `robot.backend` names.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import json
import logging
import tempfile
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agent.config import AgentConfig, load_config
from agent.console.console import attach_console
from agent.episodes import Episode, iter_episodes, load_episode, load_episodes
from agent.errors import ConfigError, DataError
from agent.loop import LoopProgress
from agent.rewards.config import make_reward_source
from agent.robot import Robot, RobotRequest, open_backend
from agent.service.notify import Notifier, notify_payload
from agent.service.runlock import RunLock
from agent.storage import atomic_write_bytes, name_part
from agent.trials import TrialStore
from agent.trials.identity import record_origin, require_same_run
from agent.trials.store import RUN_ID

log = logging.getLogger(__name__)

# The learning pieces (torch) are imported by the commands that use them, not by `register`, which
# every `owmm` invocation runs (`owmm --help` in 1 s instead of 2).

REWARD_KINDS = ("button", "clip", "sim", "terminal")


def register(sub: Any) -> None:
    bc = sub.add_parser("train-bc", help="behaviour cloning on a folder of demonstrations")
    bc.add_argument(
        "--demos",
        type=Path,
        nargs="+",
        action="extend",
        required=True,
        help="folders of *.episode.npz demonstrations, any mix of recorded and simulated (repeatable)",
    )
    bc.add_argument("--out", type=Path, required=True, help="new folder for checkpoints and metrics.csv")
    bc.set_defaults(func=run_train_bc)

    adapt = sub.add_parser("adapt", help="practise on one object and improve (iterations x rollouts)")
    adapt.add_argument("--object", required=True, help="the object id (catalogue id in simulation)")
    adapt.add_argument("--checkpoint", type=Path, help="the BC checkpoint to start from (new runs)")
    adapt.add_argument("--demos", type=Path, help="demonstrations for the offline BC term of each update")
    adapt.add_argument(
        "--run-dir", type=Path, help="the run folder (default runs/adapt-<object>, with / and : as _)"
    )
    adapt.add_argument("--iterations", type=_positive_int, help="updates (default: [adapt] iterations)")
    adapt.add_argument("--rollouts", type=_positive_int, help="rollouts per iteration (default: [adapt])")
    adapt.add_argument("--reward", choices=REWARD_KINDS, help="reward source (default: [reward] kind)")
    adapt.add_argument("--seed", type=_seed, help="seed of the robot and the run (default: config)")
    adapt.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --run-dir; with --checkpoint, start it if there is none (the service)",
    )
    adapt.add_argument("--hardware-config", type=Path, help="the hardware backend's TOML file")
    adapt.set_defaults(func=run_adapt)

    ev = sub.add_parser("eval", help="evaluate a fixed policy on one object (no learning)")
    ev.add_argument("--object", required=True)
    ev.add_argument("--checkpoint", type=Path, required=True, help="the policy checkpoint to evaluate")
    ev.add_argument("--trials", type=_positive_int, default=5)
    ev.add_argument("--greedy", action="store_true", help="the mode of each distribution, not a sample")
    ev.add_argument("--reward", choices=REWARD_KINDS)
    ev.add_argument("--seed", type=_seed)
    ev.add_argument("--out", type=Path, help="write every trial as JSON here")
    ev.add_argument("--hardware-config", type=Path)
    ev.set_defaults(func=run_eval)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


def _seed(text: str) -> int:
    # numpy's generators take seeds in [0, 2**128); the run's seeds are derived from this one
    value = int(text)
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"{value}: expected a seed in [0, 2**63)")
    return value


# ---- the one place a robot backend is opened -----------------------------------------------------------


def open_robot(config: AgentConfig, *, object_id: str, hardware_config: Path | None = None) -> Robot:
    """The unopened robot of `config.robot.backend`, through its `owmm.robots` entry point."""
    request = RobotRequest(object_id=object_id, seed=config.robot.seed, hardware_config=hardware_config)
    return open_backend(config.robot.backend, request)


def check_hardware_config(hardware_config: Path | None) -> None:
    """Load (and so check) a named hardware file up front: a wrong one exits 2 before a lock is taken or
    a run folder is written. The backend reads it again when the robot is built."""
    if hardware_config is not None:
        importlib.import_module("agent.hardware").load_hardware_config(hardware_config)


def _with_overrides(config: AgentConfig, args: argparse.Namespace) -> AgentConfig:
    adapt = config.adapt
    changes: dict[str, Any] = {}
    if getattr(args, "iterations", None) is not None:
        changes["iterations"] = args.iterations
    if getattr(args, "rollouts", None) is not None:
        changes["rollouts_per_iteration"] = args.rollouts
    if args.seed is not None:
        changes["seed"] = args.seed
    try:
        adapt = dataclasses.replace(adapt, **changes)
        robot = dataclasses.replace(config.robot, seed=args.seed) if args.seed is not None else config.robot
        reward = dataclasses.replace(config.reward, kind=args.reward) if args.reward else config.reward
    except ValueError as err:
        raise ConfigError(str(err)) from err
    return dataclasses.replace(config, adapt=adapt, robot=robot, reward=reward)


def _demos(folder: Path | None, config: AgentConfig) -> list[Episode]:
    """The offline demonstrations, each resized to the policy input as it is read: the run keeps them
    for every update, and camera frames would hold 33 times the memory for the same tensors."""
    if folder is None:
        if config.trainer.alpha > 0:
            raise ConfigError("--demos is needed: trainer.alpha > 0 mixes BC on demonstrations into updates")
        return []
    from agent.policy.dataset import at_policy_resolution  # noqa: PLC0415

    return [at_policy_resolution(load_episode(path), config.policy) for path in iter_episodes(folder)]


# ---- commands ------------------------------------------------------------------------------------------


def run_train_bc(args: argparse.Namespace) -> int:
    from agent.policy.trainer import PolicyTrainer  # noqa: PLC0415

    config = load_config(args.config)
    folders: list[Path] = list(dict.fromkeys(args.demos))  # a folder named twice counts once
    episodes = [episode for folder in folders for episode in load_episodes(folder)]
    print(
        f"behaviour cloning on {len(episodes)} demonstrations from {', '.join(map(str, folders))}", flush=True
    )
    print(demo_counts(episodes), flush=True)
    trainer = PolicyTrainer(config.policy, config.trainer, args.out)
    result = trainer.train_bc(episodes)
    print(
        f"BC: {result.epochs_run} epochs, best held-out loss {result.best_val_loss:.4f} at epoch "
        f"{result.best_epoch} ({result.train_size} train, {result.val_size} held out); "
        f"checkpoint {result.checkpoint}"
    )
    return 0


def demo_counts(episodes: Sequence[Episode]) -> str:
    """How many demonstrations each source and each object gave, one line each."""
    by_source = Counter(e.source for e in episodes)
    by_object = Counter(e.object_id for e in episodes)
    by_pair = Counter((e.object_id, e.source) for e in episodes)
    lines = ["per source: " + ", ".join(f"{k} {v}" for k, v in sorted(by_source.items()))]
    lines.append(
        "per object: "
        + ", ".join(
            f"{obj} {n}" + (" (" + ", ".join(f"{src} {by_pair[obj, src]}" for src in sorted(by_source)
                                           if by_pair[obj, src]) + ")" if len(by_source) > 1 else "")
            for obj, n in sorted(by_object.items())
        )
    )  # fmt: skip
    return "\n".join(lines)


def run_adapt(args: argparse.Namespace) -> int:
    config = _with_overrides(load_config(args.config), args)
    check_hardware_config(args.hardware_config)
    run_dir: Path = args.run_dir or Path("runs") / f"adapt-{name_part(args.object)}"
    if not RUN_ID.fullmatch(run_dir.name):
        raise ConfigError(f"--run-dir {run_dir}: its name is the run id: letters, digits, '.', '_', '-' only")
    # Before anything else, and held to the end: a second process on this folder exits 2 here.
    with RunLock(run_dir):
        return _adapt_locked(args, config, run_dir)


def _adapt_locked(args: argparse.Namespace, config: AgentConfig, run_dir: Path) -> int:
    from agent.adapters import attach_flight_recorder, build_adaptation_loop, open_loop_policy  # noqa: PLC0415
    from agent.policy.checkpoints import CheckpointStore  # noqa: PLC0415

    exists = TrialStore.exists(run_dir)
    TrialStore.require_no_orphans(run_dir)
    if exists and not args.resume:
        raise DataError(f"{run_dir} already holds a run: pass --resume to continue it, or another --run-dir")
    if args.resume and not exists and args.checkpoint is None:
        raise DataError(f"{run_dir}: no run to resume (with --checkpoint, --resume starts one)")
    if not exists and args.checkpoint is None:
        raise ConfigError("a new run needs --checkpoint (the BC checkpoint to start from)")
    if exists:
        adapt = config.adapt
        TrialStore.open_existing(run_dir).verify()  # a damaged record stops here, before the robot opens
        require_same_run(
            run_dir,
            TrialStore.open_existing(run_dir).manifest,
            object_id=args.object,
            iterations=adapt.iterations,
            rollouts_per_iteration=adapt.rollouts_per_iteration,
            seed=adapt.seed,
            checkpoint=args.checkpoint,
        )
    else:
        record_origin(run_dir, args.checkpoint)
    demos = _demos(args.demos, config)
    total = config.adapt.iterations * config.adapt.rollouts_per_iteration

    def progress(p: LoopProgress) -> None:
        reward = "none" if p.reward is None else f"{p.reward:+d}"
        print(
            f"trial {p.trial_number} of {total} (iteration {p.iteration + 1}, rollout {p.rollout + 1}): "
            f"reward {reward} from {p.reward_source}; running success {p.successes}/{p.rewarded} "
            f"({100 * p.success_rate:.0f} %)",
            flush=True,
        )

    notifier = Notifier.from_environment()
    robot = open_robot(config, object_id=args.object, hardware_config=args.hardware_config)
    recorder = attach_flight_recorder(robot, config)  # before the robot opens: it wraps the sensors
    console = attach_console(robot, config, object_id=args.object)
    loaded: list[Any] = []  # the policy, once it is loaded: the console shows its version

    def phase(name: str, trials_done: int) -> None:
        status = (
            f"update after trial {trials_done} of {total}"
            if name == "update"
            else f"trial {trials_done + 1} of {total}: {name}"
        )
        notifier.send(notify_payload(status=status, watchdog=True))
        if console is not None:
            console.feed.phase(name, trials_done, loaded[0].version if loaded else None)

    def progressed(p: LoopProgress) -> None:
        progress(p)
        if console is not None:
            console.feed.progress(p)

    with contextlib.ExitStack() as stack:
        if console is not None:  # entered first, closed last: the page shows why the run ended
            stack.enter_context(console)
        if recorder is not None:
            stack.enter_context(recorder)
        stack.enter_context(robot)
        notifier.send(notify_payload(ready=True, status=f"devices open; run {run_dir.name}"))
        policy = open_loop_policy(
            config, run_dir, init_checkpoint=None if exists else args.checkpoint, demos=demos
        )
        with make_reward_source(config.reward, sim=robot.sim) as reward:
            loop = build_adaptation_loop(
                robot,
                config=config,
                object_id=args.object,
                run_dir=run_dir,
                policy=policy,
                reward_source=reward,
                on_progress=progressed,
                on_phase=phase,
                corrections=None if console is None else console.corrections,
            )
            loaded.append(policy)
            try:
                summary = loop.run()
            except BaseException as err:
                if console is not None:
                    console.feed.finished(err)
                raise
            if console is not None:
                console.feed.finished(None)
    print(f"run {summary.run_id} ({'resumed' if summary.resumed else 'new'}): {summary.trials} trials")
    for k, (wins, rewarded) in enumerate(summary.per_iteration):
        rate = 100 * wins / rewarded if rewarded else 0.0
        print(f"iteration {k + 1}: {wins}/{rewarded} opened ({rate:.0f} %)")
    print(f"policy version {summary.policy_version}; trials in {run_dir} (owmm trials list {run_dir})")
    version = summary.deployed_version
    checkpoint = CheckpointStore(TrialStore.open_existing(run_dir).checkpoint_dir).path(version)
    print(f"handed on ([adapt] deploy = {config.adapt.deploy!r}): version {version}, {checkpoint}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from agent.adapters import evaluate_policy  # noqa: PLC0415
    from agent.policy.loop_adapter import LoopPolicy  # noqa: PLC0415
    from agent.policy.trainer import PolicyTrainer  # noqa: PLC0415

    config = _with_overrides(load_config(args.config), args)
    check_hardware_config(args.hardware_config)
    with tempfile.TemporaryDirectory(prefix="owmm-eval-") as scratch:  # the trainer writes nothing there
        trainer = PolicyTrainer(config.policy, config.trainer, Path(scratch))
        trainer.restore(args.checkpoint)
    policy = LoopPolicy(trainer, [])
    seed = config.adapt.seed

    def show(t: Any) -> None:
        print(
            f"trial {t.index + 1} of {args.trials}: reward {t.reward} from {t.reward_source}"
            f"{'; safety trip: ' + t.safety if t.safety else ''}",
            flush=True,
        )

    robot = open_robot(config, object_id=args.object, hardware_config=args.hardware_config)
    with robot, make_reward_source(config.reward, sim=robot.sim) as reward:
        trials = evaluate_policy(
            robot,
            policy,
            config=config,
            reward_source=reward,
            object_id=args.object,
            trials=args.trials,
            seed=seed,
            greedy=args.greedy,
            on_trial=show,
        )
    rewarded = [t for t in trials if t.reward is not None]
    wins = sum(t.reward == 1 for t in rewarded)
    print(f"{args.object}: {wins}/{len(rewarded)} opened with policy version {trainer.version}")
    if args.out is not None:
        body = {"object_id": args.object, "checkpoint": str(args.checkpoint), "greedy": args.greedy,
                "trials": [dataclasses.asdict(t) for t in trials]}  # fmt: skip
        atomic_write_bytes(args.out, json.dumps(body, indent=2).encode())
    return 0
