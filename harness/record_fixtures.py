"""Re-record the flight-recorder fixtures that the replay tier replays (docs/recorder.md):

    python -m harness.record_fixtures harness/fixtures/recorded

Each scenario is one trial of the whole agent on the simulated robot (the adaptation loop, perception
from the frame, a tiny BC policy, the safety monitor, the return to start on fused odometry, the sim
oracle's reward) with the flight recorder on. What makes each scenario is a setting of the simulated
world, the config or the demonstrations, never an edited bag: demonstrations that turn the wrong way
for the trip, a door-size floor no 128 x 128 frame reaches for the refusal, a T265 that drops out often
for the dropout. Everything is
seeded, so a re-recording makes the same decisions (the bags differ only in their wall-time stamp).
Each scenario's folder holds `config.toml` (give it to `owmm --config ... replay`) and `run/` (the
run folder: manifest, trial record, checkpoints, `bags/`).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.adapters import attach_flight_recorder, build_adaptation_loop, open_loop_policy
from agent.config import load_config
from agent.episodes import Episode
from agent.policy.trainer import PolicyTrainer
from agent.primitives import PrimitiveConfig
from agent.rewards.oracle import SimOracleRewardSource
from agent.trials import TrialStore
from agent.trials.record import SampledAction
from harness.backend import DEFAULT_CURRENT_THRESHOLDS_A, SimRobotOptions, open_sim_robot
from harness.catalogue import get_object
from harness.expert import expert_action
from harness.odometry_sim import VisualOdometryErrorParams

OBJECT_ID = "A1"

# The fixtures' policy (theirs and harness.record_shims_fixture's): small enough that its checkpoints
# are a few kB; BC learns the demonstrations' mean action from four random images.
TINY_POLICY_TOML = """\
[policy]
image_size_px = 16
use_depth = false
encoder_channels = [8, 16]
encoder_pool_cells = 2
feature_dim = 16
hidden_dim = 16

[trainer]
bc_max_epochs = 300
online_gradient_steps = 1
"""

# The agent's settings every scenario shares: perception as harness/experiments/perception.toml (the
# depth-plane segmenter at 128 x 128), a policy small enough that its checkpoints are a few kB, and the
# recorder on (it is off in simulation by default). Paths are relative to the repository root, where
# the replay tier runs `owmm replay`.
BASE_CONFIG = (
    """\
# Written by `python -m harness.record_fixtures`; the config this fixture was recorded with.
[adapt]
iterations = 1
rollouts_per_iteration = 1
seed = {seed}

[recorder]
record = "on"

[grasp]
source = "perception"
calibration_path = "calibration/sim/camera.toml"

[perception.segmentation]
backend = "depth_plane"
fallback = false

[perception.segmentation.depth_plane]
min_door_px = {min_door_px}
min_handle_px = 8
hull_margin_px = 4
door_refits = 1
handle_open_px = 0

"""
    + TINY_POLICY_TOML
)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One fixture: the seed of the robot and the run, and what differs from the shared settings."""

    name: str
    seed: int
    what: str
    current_thresholds_a: tuple[float, ...] = DEFAULT_CURRENT_THRESHOLDS_A
    vo_errors: VisualOdometryErrorParams = dataclasses.field(default_factory=VisualOdometryErrorParams)
    min_door_px: int = 200
    wrong_way: bool = False  # the demonstrations turn A1's first primitive the wrong way


SCENARIOS = (
    Scenario(name="success", seed=1, what="the sampled action opens A1 (the sim oracle's +1)"),
    Scenario(
        name="safety_trip",
        seed=1,
        what="a policy taught to turn A1 the wrong way: the turn against the latch trips the monitor",
        wrong_way=True,
    ),
    Scenario(
        name="perception_refusal",
        seed=1,
        what="a door must cover 100,000 px, more than a 128 x 128 frame has: every view is refused",
        min_door_px=100_000,
    ),
    Scenario(
        name="vo_dropout",
        seed=1,
        what="a T265 that drops out about twice a second, silently: the return to start runs through it",
        vo_errors=VisualOdometryErrorParams(
            dropout_rate_per_s=2.0, dropout_min_s=0.3, dropout_max_s=0.8, dropout_silent_probability=1.0
        ),
    ),
)


def tiny_demos(action: SampledAction, *, object_id: str, source: str, seed: int) -> list[Episode]:
    """Four demonstrations of `action` on random 16 x 16 images: the fixtures' tiny policy learns the
    action's mean from them, which is all a fixture needs."""
    rng = np.random.default_rng(seed)
    return [
        Episode(
            image_rgb=rng.integers(0, 255, (16, 16, 3), dtype=np.uint8),
            image_depth_m=None,
            grasp_offset=action.grasp_offset,
            types=action.types,
            params=action.params,
            object_id=object_id,
            source=source,
            stamp_ns=0,
            success=True,
        )
        for _ in range(4)
    ]


def _demos(seed: int, *, wrong_way: bool = False) -> list[Episode]:
    """The expert's A1 action; `wrong_way` negates its first parameter."""
    action = expert_action(get_object(OBJECT_ID), PrimitiveConfig(), np.random.default_rng(seed))
    if wrong_way:
        action = dataclasses.replace(action, params=(-action.params[0], *action.params[1:]))
    return tiny_demos(action, object_id=OBJECT_ID, source="record_fixtures", seed=seed)


def record(scenario: Scenario, out: Path) -> Path:
    """Record `scenario` into `out/<name>` (replacing it); returns that folder."""
    folder = out / scenario.name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    config_path = folder / "config.toml"
    config_path.write_text(BASE_CONFIG.format(seed=scenario.seed, min_door_px=scenario.min_door_px))
    config = load_config(config_path)
    run_dir = folder / "run"
    with tempfile.TemporaryDirectory(prefix="owmm-fixture-bc-") as scratch:
        trainer = PolicyTrainer(config.policy, config.trainer, Path(scratch))
        demos = _demos(scenario.seed, wrong_way=scenario.wrong_way)
        trainer.train_bc(demos)
        checkpoint = trainer.store.path(0)
        options = SimRobotOptions(
            current_thresholds_a=scenario.current_thresholds_a, visual_odometry_errors=scenario.vo_errors
        )
        robot = open_sim_robot(object_id=OBJECT_ID, seed=scenario.seed, options=options)
        recorder = attach_flight_recorder(robot, config)
        if recorder is None:
            raise RuntimeError("the fixture config must turn the recorder on")
        with recorder, robot, SimOracleRewardSource(robot.sim) as reward:  # type: ignore[arg-type]
            policy = open_loop_policy(config, run_dir, init_checkpoint=checkpoint, demos=demos)
            build_adaptation_loop(
                robot,
                config=config,
                object_id=OBJECT_ID,
                run_dir=run_dir,
                policy=policy,
                reward_source=reward,
            ).run()
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m harness.record_fixtures", description=__doc__.splitlines()[0]
    )
    parser.add_argument("out", type=Path, help="the fixtures folder (harness/fixtures/recorded)")
    parser.add_argument(
        "--only", action="append", choices=[s.name for s in SCENARIOS], help="these scenarios"
    )
    args = parser.parse_args(argv)
    for scenario in SCENARIOS:
        if args.only and scenario.name not in args.only:
            continue
        start = time.monotonic()
        folder = record(scenario, args.out)
        trial = TrialStore.open_existing(folder / "run").load_trial(0)
        size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
        print(
            f"{scenario.name}: reward {trial.reward} from {trial.reward_source}, "
            f"{len(trial.safety_events)} trips, failure {trial.failure}, {size} B, "
            f"{time.monotonic() - start:.0f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
