"""The paper's reproduction in simulation: expert demos on the 12 training objects, BC, then 5 x 5
adaptation from the BC checkpoint on each of the 8 held-out test objects with the sim oracle reward.

Measurement (two protocols, kept apart):
- per iteration: the success of that iteration's rollouts, as the paper reports it. Iteration 1's
  rollouts are sampled from the BC policy (version 0), so it is the BC-0 figure; iteration k's come
  from the policy after k - 1 updates.
- final evaluation: after the 5th update, `eval_trials` fresh trials of the adapted policy (version 5)
  on a new world of the same object, from start poses drawn with another seed, with no learning, taking
  the mode of each distribution (greedy; `greedy_eval=False` samples instead); the same protocol is run
  on the BC policy (version 0), so "BC" and "adapted" are compared under one protocol.
Every number is read back from the run folders (`runs/demo/adapt/<object>/`), which `owmm trials
list` browses. Deterministic under `seed`: each object is seeded on its own, whatever the worker order.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from agent.adapters import build_adaptation_loop, evaluate_policy, make_grasp_targets, open_loop_policy
from agent.config import AgentConfig
from agent.config.loader import to_mapping
from agent.episodes import load_episodes
from agent.errors import AgentError, DataError
from agent.loop import LoopProgress
from agent.policy.loop_adapter import LoopPolicy
from agent.policy.trainer import PolicyTrainer
from agent.rewards.oracle import SimOracleRewardSource
from agent.storage import atomic_write_bytes, name_part
from agent.trials import TrialStore, first_success_trial
from harness.catalogue import CATALOGUE_VERSION, TEST_OBJECTS, TRAINING_OBJECTS, get_object
from harness.experiments.demos import DemoReport, generate_demos, quiet_worker
from harness.experiments.plot import CATEGORY_NAMES, PAPER_ADAPTED, PAPER_BC, plot_curves
from harness.experiments.simrobot import open_practice_robot

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ReproductionSettings:
    out_dir: Path = Path("runs/demo")
    seed: int = 0
    train_objects: tuple[str, ...] = TRAINING_OBJECTS
    test_objects: tuple[str, ...] = TEST_OBJECTS
    demos_per_object: int = 10
    iterations: int = 5
    rollouts: int = 5
    eval_trials: int = 5
    # The policy keeps a floor on its exploration noise, so sampled rollouts stay noisy after learning;
    # the evaluation takes the mode of every distribution (what the policy has learned), unless asked.
    greedy_eval: bool = True
    workers: int = 2
    fresh: bool = False  # delete out_dir first; otherwise finished steps are reused and runs resumed
    agent: AgentConfig = field(default_factory=AgentConfig)  # the embedded default, as `make demo` runs


@dataclass(frozen=True, kw_only=True)
class ObjectResult:
    object_id: str
    category: str
    per_iteration: tuple[tuple[int, int], ...]  # (successes, rewarded trials) per iteration
    bc_eval: tuple[int, int]
    adapted_eval: tuple[int, int]
    safety_trips: int
    wall_s: float
    error: str | None = None  # why the run stopped early (it can be resumed), if it did
    # Adaptation trials after which the object was closed, and how many of those the scripted close
    # closed with no human (the rest: the simulated operator; or the simulator's reset when configured)
    closes: int = 0
    closes_scripted: int = 0
    adapted_version: int | None = None  # the version the run handed on (`[adapt] deploy`), evaluated
    first_success_trial: int | None = None  # 1-based number of the first trial rewarded +1; None: none


def adapt_run_dir(out_dir: Path, object_id: str) -> Path:
    """One test object's adaptation run: `adapt/<object id as one folder name>/run` (a PartNet object's
    name holds '/' and ':', which made nested folders of its path)."""
    return out_dir / "adapt" / name_part(object_id) / "run"


def _rate(pair: tuple[int, int]) -> float:
    return pair[0] / pair[1] if pair[1] else 0.0


def _say(text: str) -> None:
    print(text, flush=True)


# ---- steps ---------------------------------------------------------------------------------------------


def make_demos(settings: ReproductionSettings) -> Path:
    """Expert demos into `out/demos` (reused when a finished set with the same settings is there)."""
    folder = settings.out_dir / "demos"
    marker = folder / "demos.json"
    wanted = {
        "generator": "harness.demos.write_expert_demos",
        "catalogue_version": CATALOGUE_VERSION,
        "objects": list(settings.train_objects),
        "per_object": settings.demos_per_object,
        "seed": settings.seed,
    }
    look = settings.agent.primitives.look_position
    if look is not None:  # I_s shows the hook there: demos taken with it at the ready pose are others
        wanted["look_position"] = list(look)
    if marker.exists() and json.loads(marker.read_text()).get("settings") == wanted:
        _say(f"demos: reusing {folder}")
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    shutil.rmtree(settings.out_dir / "bc", ignore_errors=True)  # trained on other demos
    began = time.monotonic()
    n = len(settings.train_objects)

    kept: list[int] = []

    def report(r: DemoReport) -> None:
        kept.append(r.kept)
        done = sum(kept)
        _say(f"demos: {r.object_id}: {r.kept} successful expert demos ({done} in all, {n} objects)")

    reports = generate_demos(
        settings.train_objects,
        folder,
        count=settings.demos_per_object,
        seed=settings.seed,
        primitives=settings.agent.primitives,
        workers=settings.workers,
        on_object=report,
    )
    body = {
        "settings": wanted,
        "kept": {r.object_id: r.kept for r in reports},
        "wall_s": time.monotonic() - began,
    }
    atomic_write_bytes(marker, json.dumps(body, indent=2).encode())
    return folder


def train_bc(settings: ReproductionSettings, demos_dir: Path) -> Path:
    """BC on the demos (held-out split, early stopping) into `out/bc`; reused if already trained."""
    folder = settings.out_dir / "bc"
    checkpoint = folder / "checkpoints" / "policy-v00000.pt"
    if checkpoint.exists():
        _say(f"bc: reusing {checkpoint}")
        return checkpoint
    shutil.rmtree(folder, ignore_errors=True)
    cfg = settings.agent
    episodes = load_episodes(demos_dir)
    began = time.monotonic()
    _say(f"bc: training on {len(episodes)} demos")
    trainer = PolicyTrainer(cfg.policy, replace(cfg.trainer, seed=settings.seed), folder)
    result = trainer.train_bc(episodes)
    _say(
        f"bc: {result.epochs_run} epochs ({result.train_size} train, {result.val_size} held out), "
        f"best held-out loss {result.best_val_loss:.3f} at epoch {result.best_epoch}, "
        f"{time.monotonic() - began:.0f} s"
    )
    if result.checkpoint != checkpoint:
        raise DataError(f"BC wrote {result.checkpoint}, expected {checkpoint}")
    return checkpoint


@dataclass(frozen=True, kw_only=True)
class _ObjectJob:
    object_id: str
    index: int
    settings: ReproductionSettings
    demos_dir: Path
    bc_checkpoint: Path


def adapt_object(job: _ObjectJob) -> ObjectResult:
    """5 x 5 adaptation on one test object (resumed if its run folder exists), then both evaluations."""
    s = job.settings
    oid = job.object_id
    seed = s.seed * 1000 + 100 + job.index
    config = replace(
        s.agent,
        adapt=replace(s.agent.adapt, iterations=s.iterations, rollouts_per_iteration=s.rollouts, seed=seed),
        trainer=replace(s.agent.trainer, seed=seed),
    )
    began = time.monotonic()
    demos = load_episodes(job.demos_dir)
    run_dir = adapt_run_dir(s.out_dir, oid)
    total = s.iterations * s.rollouts

    def progress(p: LoopProgress) -> None:
        _say(
            f"[{oid}] trial {p.trial_number} of {total} (iteration {p.iteration + 1}, "
            f"rollout {p.rollout + 1}): reward {p.reward if p.reward is not None else 'none'}; "
            f"iteration {p.iteration_successes}/{p.iteration_rewarded}, "
            f"running success {p.successes}/{p.rewarded} ({100 * p.success_rate:.0f} %)"
        )

    with open_practice_robot(oid, seed) as robot:
        assert robot.sim is not None
        policy = open_loop_policy(config, run_dir, init_checkpoint=job.bc_checkpoint, demos=demos)
        with SimOracleRewardSource(robot.sim) as reward:
            loop = build_adaptation_loop(
                robot,
                config=config,
                object_id=oid,
                run_dir=run_dir,
                policy=policy,
                reward_source=reward,
                grasp_targets=make_grasp_targets(robot, config),
                on_progress=progress,
            )
            stopped = ""  # why the run stopped early, if it did
            try:
                summary = loop.run()
            except AgentError as err:  # reported beside the others; rerunning resumes this run
                _say(f"[{oid}] run stopped: {err}")
                stopped = f"{type(err).__name__}: {err}"
    # BC is evaluated even after a run that stopped, so that BC and adapted cover the same objects
    versions = [("bc", 0)] if stopped else [("bc", 0), ("adapted", summary.deployed_version)]
    if s.eval_trials:
        evals, eval_error = evaluate_in_turn(
            lambda version: _evaluate(job, config, run_dir, version=version, seed=seed), versions, oid
        )
    else:
        evals, eval_error = {name: (0, 0) for name, _ in versions}, ""
    stopped = stopped or eval_error
    if stopped:
        return _partial(oid, run_dir, s.iterations, stopped, began, bc_eval=evals.get("bc", (0, 0)))
    store = TrialStore.open_existing(run_dir)
    summaries = list(store.summaries())
    trips = sum(t.safety_trips for t in summaries)
    return ObjectResult(
        object_id=oid,
        category=get_object(oid).category,
        per_iteration=summary.per_iteration,
        bc_eval=evals["bc"],
        adapted_eval=evals["adapted"],
        safety_trips=trips,
        wall_s=time.monotonic() - began,
        adapted_version=summary.deployed_version,
        closes=sum(t.close is not None for t in summaries),
        closes_scripted=sum(t.close == "scripted" for t in summaries),
        first_success_trial=first_success_trial(summaries),
    )


def evaluate_in_turn(
    evaluate: Callable[[int], tuple[int, int]], versions: Sequence[tuple[str, int]], oid: str
) -> tuple[dict[str, tuple[int, int]], str]:
    """`evaluate(version)` for each named version in order, stopping at the first `AgentError` (e.g. no
    grasp target in an evaluation frame: this object only). Returns the (successes, trials) of those
    that finished, and why the rest did not ("" when all did)."""
    evals: dict[str, tuple[int, int]] = {}
    for name, version in versions:
        try:
            evals[name] = evaluate(version)
        except AgentError as err:
            _say(f"[{oid}] eval of {name} stopped: {err}")
            return evals, f"eval of {name}: {type(err).__name__}: {err}"
        _say(f"[{oid}] eval of {name} (version {version}): {evals[name][0]}/{evals[name][1]} opened")
    return evals, ""


def _partial(
    oid: str,
    run_dir: Path,
    iterations: int,
    error: str,
    began: float,
    *,
    bc_eval: tuple[int, int] = (0, 0),
) -> ObjectResult:
    summaries = list(TrialStore.open_existing(run_dir).summaries())
    per_iteration = []
    for k in range(iterations):
        rewarded = [t for t in summaries if t.iteration == k and t.reward is not None]
        per_iteration.append((sum(t.reward == 1 for t in rewarded), len(rewarded)))
    return ObjectResult(
        object_id=oid,
        category=get_object(oid).category,
        per_iteration=tuple(per_iteration),
        bc_eval=bc_eval,
        adapted_eval=(0, 0),
        safety_trips=sum(t.safety_trips for t in summaries),
        wall_s=time.monotonic() - began,
        error=error,
    )


def _evaluate(
    job: _ObjectJob, config: AgentConfig, run_dir: Path, *, version: int, seed: int
) -> tuple[int, int]:
    """The policy of `version` on a fresh world of the object, without learning; cached in a JSON file."""
    s = job.settings
    path = run_dir.parent / f"eval-v{version}.json"
    if path.exists():
        body = json.loads(path.read_text())
        return body["successes"], body["rewarded"]
    eval_seed = seed + 7919
    trainer = PolicyTrainer(config.policy, config.trainer, run_dir.parent / f"eval-v{version}")
    trainer.restore(run_dir / "checkpoints" / f"policy-v{version:05d}.pt")
    policy = LoopPolicy(trainer, [])
    with open_practice_robot(job.object_id, seed) as robot:
        assert robot.sim is not None
        with SimOracleRewardSource(robot.sim) as reward:
            trials = evaluate_policy(
                robot,
                policy,
                config=config,
                reward_source=reward,
                object_id=job.object_id,
                trials=s.eval_trials,
                seed=eval_seed,
                greedy=s.greedy_eval,
                grasp_targets=make_grasp_targets(robot, config),
            )
    rewarded = [t for t in trials if t.reward is not None]
    successes = sum(t.reward == 1 for t in rewarded)
    body = {
        "object_id": job.object_id,
        "policy_version": version,
        "greedy": s.greedy_eval,
        "seed": eval_seed,
        "successes": successes,
        "rewarded": len(rewarded),
        "trials": [asdict(t) for t in trials],
    }
    atomic_write_bytes(path, json.dumps(body, indent=2).encode())
    return successes, len(rewarded)


# ---- the whole experiment ------------------------------------------------------------------------------


def settings_record(settings: ReproductionSettings) -> dict[str, object]:
    """What the results depend on (not the worker count), as plain JSON values: one key per setting and
    per table of the agent config, so a change can be named."""
    record: dict[str, object] = {
        "catalogue_version": CATALOGUE_VERSION,
        **{
            name: getattr(settings, name)
            for name in (
                "seed",
                "train_objects",
                "test_objects",
                "demos_per_object",
                "iterations",
                "rollouts",
                "eval_trials",
                "greedy_eval",
            )
        },
        **{f"agent.{table}": values for table, values in to_mapping(settings.agent).items()},
    }
    # BC depends on the policy and on the trainer's bc_* settings only; the online ones are apart.
    trainer = record.pop("agent.trainer")
    assert isinstance(trainer, dict)
    record["agent.trainer.bc"] = {k: v for k, v in trainer.items() if k.startswith("bc_")}
    record["agent.trainer.online"] = {k: v for k, v in trainer.items() if not k.startswith("bc_")}
    return json.loads(json.dumps(record))  # tuples as lists, as they read back


def start_over_if_settings_changed(settings: ReproductionSettings) -> None:
    """Reuse finished steps only under the settings that made them. A folder made under other settings
    (or before they were recorded) keeps its demos (they carry their own marker) and loses the rest:
    BC when the policy or the trainer's BC settings changed, the adaptation runs and results always."""
    out = settings.out_dir
    marker = out / "settings.json"
    wanted = settings_record(settings)
    had = json.loads(marker.read_text()) if marker.exists() else None
    if had != wanted and any((out / name).exists() for name in ("bc", "adapt", "results.json")):
        if had is None:
            changed = ["(not recorded)"]
        else:
            changed = sorted(k for k in wanted.keys() | had.keys() if had.get(k) != wanted.get(k))
        _say(f"{out} was made with other settings ({', '.join(changed)}): starting its runs over")
        if had is None or any(k in changed for k in ("agent.policy", "agent.trainer.bc", "seed")):
            shutil.rmtree(out / "bc", ignore_errors=True)
        shutil.rmtree(out / "adapt", ignore_errors=True)
        for name in ("results.json", "results.txt", "success.png"):
            (out / name).unlink(missing_ok=True)
    atomic_write_bytes(marker, json.dumps(wanted, indent=2).encode())


def reproduce(settings: ReproductionSettings) -> list[ObjectResult]:
    """Demos, BC, adaptation on every test object, the table and the plot; returns per-object results."""
    if settings.fresh:
        shutil.rmtree(settings.out_dir, ignore_errors=True)
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    start_over_if_settings_changed(settings)
    began = time.monotonic()
    demos_dir = make_demos(settings)
    _say(f"[{time.monotonic() - began:.0f} s] demos ready")
    bc = train_bc(settings, demos_dir)
    _say(
        f"[{time.monotonic() - began:.0f} s] BC ready; adapting on {len(settings.test_objects)} test objects"
    )
    jobs = [
        _ObjectJob(object_id=oid, index=i, settings=settings, demos_dir=demos_dir, bc_checkpoint=bc)
        for i, oid in enumerate(settings.test_objects)
    ]
    if settings.workers > 1:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            settings.workers, mp_context=context, initializer=quiet_worker, max_tasks_per_child=1
        ) as pool:
            results = list(pool.map(adapt_object, jobs))
    else:
        results = [adapt_object(job) for job in jobs]
    wall = time.monotonic() - began
    table = format_table(results, settings)
    _say(table)
    label = "greedy eval" if settings.greedy_eval else "sampled eval"
    plot = plot_curves(
        results, settings.out_dir / "success.png", iterations=settings.iterations, eval_label=label
    )
    body = {
        "settings": {
            "seed": settings.seed,
            "iterations": settings.iterations,
            "rollouts": settings.rollouts,
            "eval_trials": settings.eval_trials,
            "greedy_eval": settings.greedy_eval,
            "demos_per_object": settings.demos_per_object,
            "catalogue_version": CATALOGUE_VERSION,
            "grasp_source": settings.agent.grasp.source,
        },
        "objects": [asdict(r) for r in results],
        "wall_s": wall,
    }
    atomic_write_bytes(settings.out_dir / "results.json", json.dumps(body, indent=2).encode())
    atomic_write_bytes(settings.out_dir / "results.txt", (table + "\n").encode())
    example = adapt_run_dir(settings.out_dir, settings.test_objects[0])
    _say(f"plot: {plot}")
    _say(f"results: {settings.out_dir / 'results.json'}")
    _say(f"trial records: {settings.out_dir / 'adapt'} (browse with `owmm trials list {example}`)")
    _say(f"total {wall:.0f} s")
    return results


def format_table(results: Sequence[ObjectResult], settings: ReproductionSettings) -> str:
    """Success per iteration per object and per category, beside BC and the paper's 50 % -> 95 %."""
    iters = settings.iterations
    head = f"{'object':<10}" + "".join(f"{'it' + str(k + 1):>7}" for k in range(iters))
    head += f"{'eval BC':>9}{'eval adapted':>14}{'trips':>7}{'closed by script':>18}"
    lines = [
        "success of each iteration's rollouts (iteration 1 = the BC policy, version 0) and of the",
        f"evaluation trials ({settings.eval_trials} per policy, "
        f"{'greedy' if settings.greedy_eval else 'sampled'}, no learning)",
        head,
    ]

    def adapted(r: ObjectResult) -> tuple[int, int]:
        # A run that stopped early has no adapted policy to evaluate: it fails all its evaluation trials
        return (0, settings.eval_trials) if r.error else r.adapted_eval

    def row(name: str, group: Sequence[ObjectResult]) -> str:
        cells = []
        for k in range(iters):
            pairs = [r.per_iteration[k] for r in group]
            cells.append(f"{100 * sum(p[0] for p in pairs) / max(1, sum(p[1] for p in pairs)):>6.0f}%")
        bc = sum(r.bc_eval[0] for r in group) / max(1, sum(r.bc_eval[1] for r in group))
        ad = sum(adapted(r)[0] for r in group) / max(1, sum(adapted(r)[1] for r in group))
        trips = sum(r.safety_trips for r in group)
        mark = "*" if any(r.error for r in group) else " "
        closes = f"{sum(r.closes_scripted for r in group)}/{sum(r.closes for r in group)}"
        return (
            f"{name:<10}"
            + "".join(cells)
            + f"{100 * bc:>8.0f}%{100 * ad:>13.0f}%{mark}{trips:>6}{closes:>18}"
        )

    for r in results:
        lines.append(row(r.object_id, [r]))
    lines.append("-" * len(head))
    for category in "ABCD":
        group = [r for r in results if r.category == category]
        if group:
            lines.append(row(f"{category} {CATEGORY_NAMES[category]}", group))
    lines.append(row("all", results))
    handed_on = ", ".join(f"{r.object_id} v{r.adapted_version}" for r in results if not r.error)
    routine = settings.agent.adapt.close_routine
    rest = "the simulated operator" if routine == "scripted" else "the simulator's reset, the routine off"
    lines.append(
        "closed by script = adaptation trials whose object the scripted close left closed, of those that"
        f" needed a close ([adapt] close_routine = {routine!r}; the rest were closed by {rest})"
    )
    lines.append(f"adapted = the version each run handed on ([adapt] deploy): {handed_on}")
    lines += [
        f"* {r.object_id} stopped early, counted as failing its evaluation (rerun to resume): {r.error}"
        for r in results
        if r.error
    ]
    lines.append(
        f"paper (real robot, 8 objects): BC {100 * PAPER_BC:.0f}% -> adapted {100 * PAPER_ADAPTED:.0f}%"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m harness.experiments.reproduce` runs the default reproduction."""
    del argv
    reproduce(ReproductionSettings())
    return 0


if __name__ == "__main__":
    sys.exit(main())
