"""A handle hidden in some start frames no longer stops a run (issue 19): the real perception pipeline
(harness/experiments/perception.toml) on the simulated D435's frames, with the handle painted over with
the surface behind it in chosen frames, as the arm's ready pose hid a low drawer's handle."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.adapters import evaluate_policy, make_grasp_targets, resetter_for_robot
from agent.camera.interface import RGBDFrame
from agent.config import AgentConfig, load_config
from agent.loop import AdaptationLoop
from agent.primitives import PrimitiveConfig
from agent.primitives.executor import PrimitiveExecutor
from agent.rewards.oracle import SimOracleRewardSource
from agent.robot import Robot
from agent.trials import TrialStore
from harness.backend import SimCamera
from harness.catalogue import get_object
from harness.experiments.simrobot import open_practice_robot
from harness.expert import expert_action
from harness.render import LABELS
from tests.loop.fakes import ScriptedPolicy

pytestmark = pytest.mark.sim

REPO = Path(__file__).resolve().parents[2]
# A door, where perception finds the handle at seed 0 (test_sim_grasp_perception.py) and finds nothing
# once it is hidden (a drawer front would still stand out of its cabinet like a handle).
OBJECT = "A1"
HANDLE = "nothing stands out of the door plane like a handle"


def _config() -> AgentConfig:
    config = load_config(REPO / "harness" / "experiments" / "perception.toml")
    assert config.grasp.calibration_path is not None
    grasp = dataclasses.replace(config.grasp, calibration_path=REPO / config.grasp.calibration_path)
    adapt = dataclasses.replace(config.adapt, iterations=1, rollouts_per_iteration=2, seed=0)
    return dataclasses.replace(config, grasp=grasp, adapt=adapt)


class HandleHider:
    """Wraps the simulated camera's reads: in the frames numbered in `hide` (1-based, in read order),
    the handle's pixels take the depth and colour of the leaf around it, so nothing stands out of it."""

    def __init__(self, camera: SimCamera, hide: set[int]) -> None:
        self.camera = camera
        self.hide = hide
        self.reads = 0
        self.hidden = 0
        self._read = camera.async_read

    def hide_next(self, count: int) -> None:
        """Hide the handle in the next `count` reads (from now, whatever was read before)."""
        self.hide = set(range(self.reads + 1, self.reads + 1 + count))

    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        frame = self._read(timeout_s)
        self.reads += 1
        if self.reads not in self.hide:
            return frame
        labels = self.camera.labels_for(frame)
        handle = labels == LABELS["handle"]
        assert handle.any(), "the handle must be in view for hiding it to mean anything"
        assert frame.depth_m is not None
        # The handle with a margin (its rendered edge pixels carry the leaf's label and the handle's
        # depth), filled with the plane of the leaf around it and the leaf's colour: what the camera
        # would see if the handle were not there.
        cover = cv2.dilate(handle.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        ring = cv2.dilate(cover.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool) & ~cover
        behind = ring & (labels == LABELS["leaf"])
        rows, cols = np.nonzero(behind)
        basis = np.column_stack([rows, cols, np.ones_like(rows)]).astype(np.float64)
        plane, *_ = np.linalg.lstsq(basis, frame.depth_m[behind].astype(np.float64), rcond=None)
        hidden_rows, hidden_cols = np.nonzero(cover)
        rgb, depth = frame.rgb.copy(), frame.depth_m.copy()
        depth[cover] = (
            np.column_stack([hidden_rows, hidden_cols, np.ones_like(hidden_rows)]) @ plane
        ).astype(np.float32)
        rgb[cover] = np.median(rgb[behind], axis=0).astype(np.uint8)
        self.hidden += 1
        return frame._replace(rgb=rgb, depth_m=depth)


@pytest.fixture
def robot() -> Iterator[Robot]:
    with open_practice_robot(OBJECT, 0) as robot:
        yield robot


def _hider(robot: Robot, hide: set[int]) -> HandleHider:
    assert isinstance(robot.camera, SimCamera)
    hider = HandleHider(robot.camera, hide)
    robot.camera.async_read = hider.async_read  # type: ignore[method-assign]
    return hider


def _expert() -> ScriptedPolicy:
    action = expert_action(get_object(OBJECT), PrimitiveConfig(), np.random.default_rng(0), noise=0.0)
    return ScriptedPolicy([action])


def test_a_handle_hidden_at_a_trials_start_pose_is_found_from_a_fresh_view_and_the_run_finishes(
    robot: Robot, tmp_path: Path
) -> None:
    config = _config()
    attempts = config.adapt.grasp_target_attempts
    hider = _hider(robot, set())

    def hide_trial_1(phase: str, trials_done: int) -> None:  # its start-pose frames, however many came before
        if (phase, trials_done) == ("perceive", 1):
            hider.hide_next(attempts)

    assert robot.sim is not None
    loop = AdaptationLoop(
        robot=robot,
        policy=_expert(),
        executor=PrimitiveExecutor(config.primitives),
        resetter=resetter_for_robot(robot, config.odometry),
        grasp_targets=make_grasp_targets(robot, config),
        reward_source=SimOracleRewardSource(robot.sim).open(),
        run_dir=tmp_path / "run",
        object_id=OBJECT,
        config=config.adapt,
        on_phase=hide_trial_1,
    )
    summary = loop.run()
    trial = TrialStore.open_existing(tmp_path / "run").load_trial(1)
    assert (summary.trials, hider.hidden) == (2, attempts)
    refusals = [n for n in trial.notes if n.startswith("no grasp target")]
    assert [n.split(":")[0] for n in refusals] == [
        f"no grasp target in start frame {k}" for k in range(1, attempts + 1)
    ]
    assert all(HANDLE in n for n in refusals)
    assert any(n.startswith("fresh view 1: stepping to") for n in trial.notes)
    assert trial.failure is None
    assert trial.grasp_target is not None
    assert trial.grasp_target.source == "perception"


def test_an_evaluation_goes_on_past_a_trial_whose_handle_is_hidden_from_every_view(robot: Robot) -> None:
    config = _config()
    per_trial = (1 + config.adapt.view_steps.views) * config.adapt.grasp_target_attempts
    hider = _hider(robot, set(range(1, 1 + per_trial)))  # every frame of evaluation trial 0
    assert robot.sim is not None
    with SimOracleRewardSource(robot.sim) as reward:
        trials = evaluate_policy(
            robot,
            _expert(),  # type: ignore[arg-type]
            config=config,
            reward_source=reward,
            object_id=OBJECT,
            trials=2,
            seed=0,
            grasp_targets=make_grasp_targets(robot, config),
        )
    assert hider.hidden == per_trial
    assert [(t.index, t.reward, t.reward_source, t.types) for t in trials[:1]] == [(0, 0, "loop", ())]
    assert trials[0].failure is not None
    assert trials[0].failure.startswith("no_grasp_target: ")
    assert HANDLE in trials[0].failure
    assert (trials[1].failure, trials[1].reward in (-1, 0, 1), len(trials[1].types) > 0) == (None, True, True)
