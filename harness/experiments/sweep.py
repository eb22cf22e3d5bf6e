"""`owmm experiment sweep`: a grid of seeds x object sets x options, one cell per Ray task.

A cell is one seed, one object set (`catalogue`: the catalogue's held-out test objects; `openworld`: the
open-world generator's held-out set of that seed, `harness.openworld.open_world_set`) and one option (an
override of the agent config, with a `[sweep]` table for what the sweep itself varies: the methods
evaluated, the reward noise, the KNN embedding). It runs demos and BC (cached per seed under
`cache/`, shared by every cell they are valid for), the adaptation when the option evaluates `adapted`,
and a greedy evaluation of each method on every object, all through the harness's ordinary trial.

Results: one folder per sweep (`--out`): `sweep.json` (the grid), `cells/<cell>.json` (written
atomically when a cell ends; a cell with a result file is never run again, so a killed sweep goes on
from the cells done), `summary.txt` / `summary.json` (sweep_summary.py) and `sweep.png`.
Cells run on Ray when it is installed (a local Ray started and stopped here, or `--address` of a
cluster), else in a local process pool; `serial` runs them one after another in this process.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import multiprocessing
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agent.adapters import (
    EvaluatedPolicy,
    build_adaptation_loop,
    evaluate_policy,
    make_grasp_targets,
    open_loop_policy,
)
from agent.config import AgentConfig, from_mapping, to_mapping
from agent.config.loader import load_toml
from agent.episodes import Episode, load_episodes
from agent.errors import AgentError, ConfigError
from agent.loop.protocols import Executor
from agent.policy.knn import (
    ClosedLoopKNNExecutor,
    KNNConfig,
    KNNPolicy,
    StepFrames,
    StepIndex,
    make_embedder,
    replay,
)
from agent.policy.loop_adapter import LoopPolicy
from agent.policy.trainer import PolicyTrainer
from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from agent.rewards.interface import RewardSource
from agent.rewards.noisy import NoisyRewardSource
from agent.rewards.oracle import SimOracleRewardSource
from agent.storage import atomic_write_bytes
from harness.catalogue import CATALOGUE_VERSION, TEST_OBJECTS, TRAINING_OBJECTS, get_object
from harness.experiments.demos import quiet_worker
from harness.experiments.reproduce import ReproductionSettings, make_demos, train_bc
from harness.experiments.simrobot import open_practice_robot
from harness.experiments.sweep_summary import (
    Summary,
    cell_from_record,
    format_summary,
    summarise,
    summary_record,
)

log = logging.getLogger(__name__)

METHODS = ("bc", "knn_open", "knn_closed", "adapted")
OBJECT_SETS = ("catalogue", "openworld")
Backend = Literal["auto", "ray", "pool", "serial"]
RAY_INSTALL = "pip install -c constraints.txt -e '.[sweep]'"


class SweepError(ConfigError):
    """A grid that cannot run: a wrong option file, or a folder holding another sweep."""


# ---- the grid -------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class CellScale:
    """How big one cell is (the paper's protocol by default: 3 training objects x 10 demos per category,
    2 test objects per category, 5 x 5 adaptation, 5 evaluation trials per method)."""

    train_per_category: int = 3
    test_per_category: int = 2
    max_test_objects: int | None = None  # the first N of the set (after the per-category choice)
    demos_per_object: int = 10
    iterations: int = 5
    rollouts: int = 5
    eval_trials: int = 5
    greedy_eval: bool = True
    # The open-world set: candidates kept when the expert opens them in 90 % of this many trials
    openworld_expert_trials: int = 10
    # BC's demos for the open-world set: the generator's training set of the same seed, or the catalogue's
    openworld_training: Literal["openworld", "catalogue"] = "openworld"

    def __post_init__(self) -> None:
        for name in ("train_per_category", "test_per_category", "demos_per_object", "iterations", "rollouts"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected at least 1")
        if self.eval_trials < 1 or self.openworld_expert_trials < 1:
            raise ValueError("eval_trials and openworld_expert_trials must be at least 1")
        if self.max_test_objects is not None and self.max_test_objects < 1:
            raise ValueError(f"max_test_objects = {self.max_test_objects!r}: expected at least 1")


@dataclass(frozen=True, kw_only=True)
class SweepSection:
    """An option file's `[sweep]` table: what the sweep varies besides the agent config."""

    methods: tuple[str, ...] = ("bc", "adapted")
    # The simulated operator presses the wrong key on this share of adaptation trials (0: the oracle)
    reward_flip_probability: float = 0.0
    knn: KNNConfig = field(default_factory=KNNConfig)

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods or len(set(self.methods)) != len(self.methods):
            raise ValueError(
                f"methods = {list(self.methods)!r}: expected distinct names from {list(METHODS)}"
            )
        if not 0.0 <= self.reward_flip_probability <= 1.0:
            raise ValueError(f"reward_flip_probability = {self.reward_flip_probability!r}: expected 0 .. 1")


@dataclass(frozen=True, kw_only=True)
class SweepOption:
    """One option: a name, the agent config it runs with (as a TOML mapping) and its `[sweep]` table."""

    name: str
    config: Mapping[str, Any]
    sweep: SweepSection
    source: str  # the file it came from ("" for the base config alone)
    digest: str  # SHA-256 of what the option means (base config and file), for a resume's check

    def agent_config(self) -> AgentConfig:
        return from_mapping(AgentConfig, self.config)


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = (
            _merge(out[key], value)
            if isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
            else value
        )
    return out


def load_option(spec: str, *, base: Mapping[str, Any], methods: Sequence[str]) -> SweepOption:
    """`NAME` (the base config) or `NAME=FILE.toml` (the file's tables over the base config); `methods`
    when the file's `[sweep]` table names none. The merged config is validated here."""
    name, _, path = spec.partition("=")
    if not name or not name.replace("-", "").replace("_", "").isalnum():
        raise SweepError(
            f"option {spec!r}: expected NAME or NAME=FILE.toml, NAME of letters, digits, - and _"
        )
    overrides: dict[str, Any] = load_toml(Path(path)) if path else {}
    section = dict(overrides.pop("sweep", {}))
    section.setdefault("methods", list(methods))
    try:
        sweep = from_mapping(SweepSection, section, key="sweep")
    except ConfigError as err:
        raise SweepError(f"option {name} ({path or 'base'}): {err}") from err
    merged = _merge(base, overrides)
    try:
        from_mapping(AgentConfig, merged)
    except ConfigError as err:
        raise SweepError(f"option {name} ({path or 'base'}): {err}") from err
    body = json.dumps({"config": merged, "sweep": to_mapping(sweep)}, sort_keys=True, default=str)
    return SweepOption(
        name=name,
        config=merged,
        sweep=sweep,
        source=path,
        digest=hashlib.sha256(body.encode()).hexdigest(),
    )


@dataclass(frozen=True, kw_only=True)
class CellSpec:
    sweep_dir: Path
    seed: int
    object_set: str
    option: SweepOption
    scale: CellScale

    @property
    def cell_id(self) -> str:
        return f"seed{self.seed}-{self.object_set}-{self.option.name}"


def grid(
    sweep_dir: Path,
    *,
    seeds: Sequence[int],
    object_sets: Sequence[str],
    options: Sequence[SweepOption],
    scale: CellScale,
) -> list[CellSpec]:
    """Every cell, option-major: the first cells at once are other seeds (each building its own demos
    and BC) rather than the options of one seed waiting on the same cache; later options reuse it."""
    bad = [s for s in object_sets if s not in OBJECT_SETS]
    if bad:
        raise SweepError(f"object set {bad[0]!r}: expected one of {list(OBJECT_SETS)}")
    names = [o.name for o in options]
    if len(set(names)) != len(names) or not names:
        raise SweepError(f"options {names}: expected one or more distinct names")
    if len(set(seeds)) != len(seeds) or not seeds:
        raise SweepError(f"seeds {list(seeds)}: expected one or more distinct seeds")
    return [
        CellSpec(sweep_dir=sweep_dir, seed=seed, object_set=s, option=o, scale=scale)
        for o in options
        for s in object_sets
        for seed in seeds
    ]


def grid_record(cells: Sequence[CellSpec]) -> dict[str, Any]:
    """What the sweep folder's results mean (sweep.json): a resume must ask for exactly this."""
    first = cells[0]
    return json.loads(
        json.dumps(
            {
                "catalogue_version": CATALOGUE_VERSION,
                "seeds": sorted({c.seed for c in cells}),
                "object_sets": list(dict.fromkeys(c.object_set for c in cells)),
                "options": {
                    c.option.name: {"source": c.option.source, "digest": c.option.digest} for c in cells
                },
                "scale": asdict(first.scale),
            }
        )
    )


# ---- one cell --------------------------------------------------------------------------------------------


def _say(text: str) -> None:
    print(text, flush=True)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock (flock) on `path`: cells of one seed build its demos and BC once."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _digest(body: object) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _per_category(objects: Sequence[str], n: int) -> tuple[str, ...]:
    kept: list[str] = []
    for category in "ABCD":
        kept += [o for o in objects if get_object(o).category == category][:n]
    return tuple(kept)


def _openworld(cache: Path, seed: int, *, per_category: int, trials: int, training: bool) -> tuple[str, ...]:
    from harness.openworld import open_world_set  # noqa: PLC0415 (the expert checks need pybullet)

    kind = "training" if training else "heldout"
    path = cache / "openworld" / f"{kind}-seed{seed}-pc{per_category}-t{trials}.json"
    with _locked(path.with_suffix(".lock")):
        if path.exists():
            return tuple(json.loads(path.read_text())["names"])
        world = open_world_set(seed, per_category=per_category, expert_trials=trials, training=training)
        body = {"names": list(world.names), "candidates": [asdict(c) for c in world.candidates]}
        atomic_write_bytes(path, json.dumps(body, indent=2).encode())
    return world.names


def cell_objects(spec: CellSpec) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(training objects for the demos, test objects) of the cell."""
    s = spec.scale
    cache = spec.sweep_dir / "cache"
    if spec.object_set == "catalogue":
        test = _per_category(TEST_OBJECTS, s.test_per_category)
        train = _per_category(TRAINING_OBJECTS, s.train_per_category)
    else:
        trials = s.openworld_expert_trials
        test = _openworld(cache, spec.seed, per_category=s.test_per_category, trials=trials, training=False)
        if s.openworld_training == "openworld":
            train = _openworld(
                cache, spec.seed, per_category=s.train_per_category, trials=trials, training=True
            )
        else:
            train = _per_category(TRAINING_OBJECTS, s.train_per_category)
    if s.max_test_objects is not None:
        test = test[: s.max_test_objects]
    return train, test


def _bc_folder(spec: CellSpec, config: AgentConfig, train: Sequence[str]) -> tuple[Path, Path]:
    """Demos and BC for the cell, made once per (seed, training objects, demo count, and the settings
    they depend on) and shared; (demos folder, BC checkpoint)."""
    trainer = to_mapping(config.trainer)
    key = _digest(
        {
            "seed": spec.seed,
            "train": list(train),
            "per_object": spec.scale.demos_per_object,
            "primitives": to_mapping(config.primitives),
            "policy": to_mapping(config.policy),
            "trainer.bc": {k: v for k, v in trainer.items() if k.startswith("bc_")},
        }
    )
    folder = spec.sweep_dir / "cache" / f"bc-seed{spec.seed}-{key}"
    settings = ReproductionSettings(
        out_dir=folder,
        seed=spec.seed,
        train_objects=tuple(train),
        demos_per_object=spec.scale.demos_per_object,
        workers=1,
        agent=config,
    )
    with _locked(folder.with_suffix(".lock")):
        demos = make_demos(settings)
        checkpoint = train_bc(settings, demos)
    return demos, checkpoint


class _FrameRecorder(PrimitiveExecutor):
    """The expert's executor, keeping the camera frame seen before each constrained primitive."""

    frames: list[Any]

    def run_primitive(self, robot: Any, kind: Any, c: float, *, track: Any = None) -> Any:
        self.frames.append(robot.camera.async_read(2.0).rgb)
        return super().run_primitive(robot, kind, c, track=track)


def step_frames(demos_dir: Path, demos: Sequence[Episode], primitives: PrimitiveConfig) -> list[StepFrames]:
    """Each demonstration replayed where it was recorded (its object, its seed) with the frame before
    each step kept, for the closed-loop KNN; cached beside the demos. A replay cut short (a trip) has
    fewer frames than steps and is left out."""
    from harness.backend import open_sim_robot  # noqa: PLC0415 (pybullet)
    from harness.expert import run_trial  # noqa: PLC0415

    path = demos_dir.parent / "step-frames.npz"
    with _locked(path.with_suffix(".lock")):
        if not path.exists():
            arrays: dict[str, Any] = {}
            for j, episode in enumerate(demos):
                seed = int(dict(episode.extra)["seed"])
                with open_sim_robot(object_id=episode.object_id, seed=seed) as robot:
                    recorder = _FrameRecorder(primitives)
                    recorder.frames = []
                    recorder.look(robot)
                    robot.camera.read()
                    run_trial(robot, replay(episode), executor=recorder)
                if len(recorder.frames) == len(episode.types):
                    arrays[f"demo{j:04d}"] = np.stack(recorder.frames)
            buffer = _npz(arrays)
            atomic_write_bytes(path, buffer)
    with np.load(path) as data:
        return [StepFrames(episode=demos[int(k[4:])], frames=tuple(data[k])) for k in sorted(data.files)]


def _npz(arrays: Mapping[str, Any]) -> bytes:
    import io  # noqa: PLC0415

    out = io.BytesIO()
    np.savez_compressed(out, **arrays)
    return out.getvalue()


def _restored(config: AgentConfig, checkpoint: Path, folder: Path) -> LoopPolicy:
    trainer = PolicyTrainer(config.policy, config.trainer, folder)
    trainer.restore(checkpoint)
    return LoopPolicy(trainer, [])


def _evaluate(
    object_id: str,
    seed: int,
    config: AgentConfig,
    scale: CellScale,
    make: Callable[[], tuple[EvaluatedPolicy, Executor | None]],
) -> tuple[tuple[int, int], list[dict[str, Any]]]:
    """`scale.eval_trials` trials of a fixed policy on a fresh world of the object (evaluate_policy)."""
    policy, executor = make()
    trials: list[dict[str, Any]] = []
    with open_practice_robot(object_id, seed) as robot, SimOracleRewardSource(robot.sim) as reward:  # type: ignore[arg-type]
        got = evaluate_policy(
            robot,
            policy,
            config=config,
            reward_source=reward,
            object_id=object_id,
            trials=scale.eval_trials,
            seed=seed + 7919,
            greedy=scale.greedy_eval,
            grasp_targets=make_grasp_targets(robot, config),
            executor=executor,
            on_trial=lambda t: trials.append(
                {
                    **asdict(t),
                    "knn_steps": [
                        {**asdict(s), "kind": s.kind.name} for s in getattr(executor, "history", [])
                    ],
                }
            ),
        )
    rewarded = [t for t in got if t.reward is not None]
    return (sum(t.reward == 1 for t in rewarded), len(rewarded)), trials


def _adapt(
    spec: CellSpec,
    *,
    object_id: str,
    seed: int,
    config: AgentConfig,
    bc: Path,
    demos: Sequence[Episode],
    run_dir: Path,
) -> tuple[tuple[tuple[int, int], ...], int, list[int]]:
    """5 x 5 (the cell's scale) adaptation from BC; (per-iteration success, version handed on, flipped)."""
    policy = open_loop_policy(config, run_dir, init_checkpoint=bc, demos=demos)
    flipped: list[int] = []
    with open_practice_robot(object_id, seed) as robot:
        assert robot.sim is not None
        oracle = SimOracleRewardSource(robot.sim)
        p = spec.option.sweep.reward_flip_probability
        reward: RewardSource = NoisyRewardSource(oracle, flip_probability=p, seed=seed) if p > 0 else oracle
        with reward:
            loop = build_adaptation_loop(
                robot,
                config=config,
                object_id=object_id,
                run_dir=run_dir,
                policy=policy,
                reward_source=reward,
                grasp_targets=make_grasp_targets(robot, config),
            )
            summary = loop.run()
        if isinstance(reward, NoisyRewardSource):
            flipped = list(reward.flipped)
    return summary.per_iteration, summary.deployed_version, flipped


def run_cell(spec: CellSpec) -> dict[str, Any]:
    """One cell from scratch (its work folder is emptied first, so a cell killed half-way and run again
    gives what an uninterrupted one gives); its result as plain JSON values."""
    began = time.monotonic()
    s = spec.scale
    base = spec.option.agent_config()
    train, test = cell_objects(spec)
    demos_dir, bc = _bc_folder(spec, base, train)
    demos = load_episodes(demos_dir)
    methods = spec.option.sweep.methods
    knn_cfg = spec.option.sweep.knn
    embedder = make_embedder(knn_cfg) if any(m.startswith("knn") for m in methods) else None
    index: StepIndex | None = None
    if "knn_closed" in methods:
        assert embedder is not None
        index = StepIndex(step_frames(demos_dir, demos, base.primitives), embedder, k=knn_cfg.k)
    work = spec.sweep_dir / "work" / spec.cell_id
    shutil.rmtree(work, ignore_errors=True)
    objects: list[dict[str, Any]] = []
    for i, oid in enumerate(test):
        seed = spec.seed * 1000 + 100 + i  # as the reproduction seeds its objects
        config = replace(
            base,
            adapt=replace(base.adapt, iterations=s.iterations, rollouts_per_iteration=s.rollouts, seed=seed),
            trainer=replace(base.trainer, seed=seed),
        )
        record: dict[str, Any] = {"object_id": oid, "category": get_object(oid).category, "evals": {}}
        record.update(per_iteration=[], flipped=[], trials={}, error=None)
        run_dir = work / oid / "run"
        adapted: int | None = None
        for method in methods:
            try:
                if method == "adapted":
                    per_iteration, adapted, flipped = _adapt(
                        spec, object_id=oid, seed=seed, config=config, bc=bc, demos=demos, run_dir=run_dir
                    )
                    record.update(per_iteration=[list(p) for p in per_iteration], flipped=flipped)
                    checkpoint = run_dir / "checkpoints" / f"policy-v{adapted:05d}.pt"
                    make = _fixed(_restored, config, checkpoint, work / oid / "eval-adapted")
                elif method == "bc":
                    make = _fixed(_restored, config, bc, work / oid / "eval-bc")
                else:
                    assert embedder is not None
                    knn = KNNPolicy(demos, embedder, k=knn_cfg.k)
                    closed = None
                    if method == "knn_closed":
                        assert index is not None
                        closed = ClosedLoopKNNExecutor(
                            config.primitives, index, frame_timeout_s=config.adapt.frame_timeout_s
                        )
                    make = _constant(knn, closed)
                got, trials = _evaluate(oid, seed, config, s, make)
            except AgentError as err:  # this object's run or evaluation stopped: it fails what is left
                _say(f"[{spec.cell_id}] {oid}: {method} stopped: {err}")
                record["error"] = f"{method}: {type(err).__name__}: {err}"
                for rest in methods[methods.index(method) :]:
                    record["evals"][rest] = [0, s.eval_trials]
                break
            record["evals"][method] = list(got)
            record["trials"][method] = trials
        objects.append(record)
    return {
        "cell": spec.cell_id,
        "seed": spec.seed,
        "object_set": spec.object_set,
        "option": spec.option.name,
        "option_digest": spec.option.digest,
        "scale": asdict(spec.scale),
        "train_objects": list(train),
        "test_objects": list(test),
        "demos": len(demos),
        "objects": objects,
        "wall_s": time.monotonic() - began,
    }


def _fixed(
    restore: Callable[[AgentConfig, Path, Path], LoopPolicy],
    config: AgentConfig,
    checkpoint: Path,
    folder: Path,
) -> Callable[[], tuple[EvaluatedPolicy, Executor | None]]:
    return lambda: (restore(config, checkpoint, folder), None)


def _constant(
    policy: EvaluatedPolicy, executor: Executor | None
) -> Callable[[], tuple[EvaluatedPolicy, Executor | None]]:
    return lambda: (policy, executor)


CellFunction = Callable[[CellSpec], dict[str, Any]]


def _cell_in_worker(spec: CellSpec, cell: CellFunction | None = None) -> dict[str, Any]:
    quiet_worker()
    return (cell or run_cell)(spec)


# ---- the sweep ----------------------------------------------------------------------------------------


def progress_line(done: int, total: int, elapsed_s: float, finished_here: int, width: int = 24) -> str:
    """`[#####---] 5/16 cells, 3m20s elapsed, ~4m10s left`: time left from this run's own pace (cells
    finished since it started), unknown before its first."""
    filled = round(width * done / total) if total else width
    bar = "#" * filled + "-" * (width - filled)
    left = "time left unknown"
    if finished_here and done < total:
        left = f"~{_duration(elapsed_s / finished_here * (total - done))} left"
    elif done >= total:
        left = "done"
    return f"[{bar}] {done}/{total} cells, {_duration(elapsed_s)} elapsed, {left}"


def _duration(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def _result_path(spec: CellSpec) -> Path:
    return spec.sweep_dir / "cells" / f"{spec.cell_id}.json"


def finished(spec: CellSpec) -> bool:
    path = _result_path(spec)
    if not path.exists():
        return False
    return json.loads(path.read_text()).get("option_digest") == spec.option.digest


def claim_folder(cells: Sequence[CellSpec]) -> None:
    """Write sweep.json, or check that the folder's holds the same grid (a resume). More seeds may be
    added to a sweep (its cells are independent): sweep.json then lists every seed asked for so far."""
    sweep_dir = cells[0].sweep_dir
    path = sweep_dir / "sweep.json"
    wanted = grid_record(cells)
    if path.exists():
        had = json.loads(path.read_text())
        changed = sorted(
            k for k in wanted.keys() | had.keys() if k != "seeds" and had.get(k) != wanted.get(k)
        )
        if changed:
            raise SweepError(
                f"{sweep_dir} holds another sweep (it differs in {', '.join(changed)}): name a new --out"
            )
        wanted["seeds"] = sorted(set(had.get("seeds", [])) | set(wanted["seeds"]))
        if wanted == had:
            return
    atomic_write_bytes(path, json.dumps(wanted, indent=2).encode())


@dataclass(frozen=True, kw_only=True)
class SweepRun:
    cells: int
    ran: int
    reused: int
    failed: tuple[str, ...]
    wall_s: float
    backend: str


def _ray_backend(address: str | None, workers: int) -> Any:
    try:
        import ray  # noqa: PLC0415 (the optional extra)
    except ImportError:
        return None
    return ray


def run_cells(
    cells: Sequence[CellSpec],
    *,
    backend: Backend = "auto",
    address: str | None = None,
    workers: int = 2,
    say: Callable[[str], None] = _say,
    cell: CellFunction | None = None,
) -> SweepRun:
    """Run every cell without a result; each result is written atomically as it comes back. `cell`
    replaces `run_cell` (a module-level function, for the pool and Ray to import)."""
    claim_folder(cells)
    todo = [c for c in cells if not finished(c)]
    reused = len(cells) - len(todo)
    began = time.monotonic()
    done = reused
    failed: list[str] = []
    tty = sys.stderr.isatty()

    def report(spec: CellSpec, body: dict[str, Any] | None, error: str | None) -> None:
        nonlocal done
        if body is not None:
            atomic_write_bytes(_result_path(spec), json.dumps(body, indent=2, default=str).encode())
            done += 1
        else:
            failed.append(f"{spec.cell_id}: {error}")
            say(f"cell {spec.cell_id} failed (it runs again next time): {error}")
        line = progress_line(done, len(cells), time.monotonic() - began, done - reused)
        print(("\r" if tty else "") + line, end="" if tty else "\n", file=sys.stderr, flush=True)

    say(f"sweep: {len(cells)} cells, {reused} already done, {len(todo)} to run")
    chosen: str = backend
    ray = None
    if backend in ("auto", "ray"):
        ray = _ray_backend(address, workers)
        if ray is None:
            if backend == "ray" or address is not None:
                raise SweepError(f"Ray is not installed: {RAY_INSTALL}")
            say(
                f"Ray is not installed ({RAY_INSTALL}):"
                f" running the grid in a local pool of {workers} processes"
            )
            chosen = "pool"
        else:
            chosen = "ray"
    if todo and chosen == "ray":
        assert ray is not None
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        try:
            remote = ray.remote(num_cpus=1, max_retries=0)(_cell_in_worker)
            pending = {remote.remote(spec, cell): spec for spec in todo}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                spec = pending.pop(ready[0])
                try:
                    report(spec, ray.get(ready[0]), None)
                except Exception as err:  # a cell's bug: reported, the rest go on
                    report(spec, None, f"{type(err).__name__}: {err}")
        finally:
            ray.shutdown()
    elif todo and chosen == "pool":
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_cell_in_worker, spec, cell): spec for spec in todo}
            while futures:
                ready, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                for future in ready:
                    spec = futures.pop(future)
                    try:
                        report(spec, future.result(), None)
                    except Exception as err:
                        report(spec, None, f"{type(err).__name__}: {err}")
    elif todo:
        for spec in todo:
            try:
                report(spec, (cell or run_cell)(spec), None)
            except Exception as err:
                report(spec, None, f"{type(err).__name__}: {err}")
    if tty:
        print(file=sys.stderr)
    return SweepRun(
        cells=len(cells),
        ran=len(todo) - len(failed),
        reused=reused,
        failed=tuple(failed),
        wall_s=time.monotonic() - began,
        backend=chosen,
    )


def summarise_folder(cells: Sequence[CellSpec], *, confidence: float = 0.95) -> tuple[Summary, str]:
    """The summary of the finished cells: summary.txt, summary.json and sweep.png in the sweep folder."""
    from harness.experiments.sweep_plot import plot_sweep  # noqa: PLC0415 (matplotlib)

    sweep_dir = cells[0].sweep_dir
    results = [cell_from_record(json.loads(_result_path(c).read_text())) for c in cells if finished(c)]
    options = list(dict.fromkeys(c.option.name for c in cells))
    methods = list(dict.fromkeys(m for c in cells for m in c.option.sweep.methods))
    summary = summarise(results, options=options, methods=methods, confidence=confidence)
    missing = [c.cell_id for c in cells if not finished(c)]
    text = format_summary(summary)
    record = summary_record(summary)
    sets = list(dict.fromkeys(c.object_set for c in cells))
    if len(sets) > 1:  # and each object set on its own (units of that set only)
        record["by_object_set"] = {}
        for name in sets:
            part = summarise(
                [r for r in results if r.object_set == name],
                options=options,
                methods=methods,
                confidence=confidence,
            )
            text += f"\n\nobject set {name} alone\n" + format_summary(part)
            record["by_object_set"][name] = summary_record(part)
    text = (
        f"{len(results)} of {len(cells)} cells finished"
        + (f" (missing: {', '.join(missing)})" if missing else "")
        + "\n"
        + text
    )
    atomic_write_bytes(sweep_dir / "summary.txt", (text + "\n").encode())
    atomic_write_bytes(sweep_dir / "summary.json", json.dumps(record, indent=2).encode())
    if results:
        plot_sweep(summary, sweep_dir / "sweep.png")
    return summary, text
