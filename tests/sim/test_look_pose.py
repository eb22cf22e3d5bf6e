"""The look pose (`PrimitiveConfig.look_position`): the hook leaves the D435's view for I_s, so a low
handle that the ready pose hid gets a target; unset, the hook stays where it was. The aside pose
(`refusal_look_position`): the same view, taken only when the ready pose's frames were refused."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from agent.adapters import make_grasp_targets
from agent.config import AgentConfig, load_config
from agent.loop.grasp import perceive_from_views
from agent.perception.geometry import PerceptionError
from agent.primitives import PrimitiveExecutor
from agent.safety import SafetyEvent
from agent.trials.record import ResetReport
from agent.types import Pose2D
from harness.experiments.simrobot import open_practice_robot
from harness.render import LABELS

pytestmark = pytest.mark.sim

REPO = Path(__file__).resolve().parents[2]
# An open-world cabinet with its handle at 0.49 m: behind the hook at the ready pose (no handle pixels).
LOW_CABINET = "world:C:3000003"
LOOK = (0.2, -0.3, 0.05)
T = TypeVar("T")


def _config(look: tuple[float, float, float] | None) -> AgentConfig:
    config = load_config(REPO / "harness" / "experiments" / "perception.toml")
    return dataclasses.replace(
        config,
        grasp=dataclasses.replace(config.grasp, calibration_path=REPO / "calibration/sim/camera.toml"),
        primitives=dataclasses.replace(config.primitives, look_position=look),
    )


def _start_view(look: tuple[float, float, float] | None) -> tuple[dict[str, int], float | None]:
    """Pixels per label in I_s and the grasp target's distance from the true handle (None: refused)."""
    config = _config(look)
    with open_practice_robot(LOW_CABINET, 0) as robot:
        assert robot.sim is not None
        before = robot.arm.ee_pose()
        assert PrimitiveExecutor(config.primitives).look(robot)
        if look is None:
            assert robot.arm.ee_pose() == before  # nothing moved
        frame = robot.camera.async_read(1.0)
        labels = robot.camera.labels_for(frame)  # type: ignore[attr-defined]
        pixels = {name: int((labels == value).sum()) for name, value in LABELS.items()}
        try:
            target = make_grasp_targets(robot, config).grasp_target(robot, frame)
        except PerceptionError:
            return pixels, None
        truth = robot.sim.privileged_grasp_target()
        return pixels, float(np.linalg.norm(np.subtract(target.p_base, truth.p_base)))


def test_at_the_ready_pose_the_hook_hides_a_low_handle() -> None:
    pixels, error_m = _start_view(None)
    assert pixels["robot"] > 500
    assert pixels["handle"] == 0
    assert error_m is None


def test_at_the_look_pose_the_hook_is_out_of_view_and_the_low_handle_is_found() -> None:
    pixels, error_m = _start_view(LOOK)
    assert pixels["robot"] == 0
    assert pixels["handle"] >= 8
    assert error_m is not None
    assert error_m < 0.05


def test_a_refused_ready_pose_view_is_tried_again_with_the_hook_aside() -> None:
    config = _config(None)
    config = dataclasses.replace(
        config, primitives=dataclasses.replace(config.primitives, refusal_look_position=LOOK)
    )
    executor = PrimitiveExecutor(config.primitives)
    notes: list[str] = []
    with open_practice_robot(LOW_CABINET, 0) as robot:
        assert robot.sim is not None
        start = robot.base.wheel_odometry().pose
        view = perceive_from_views(
            robot,
            make_grasp_targets(robot, config),
            _NoSteps(),
            _unguarded,
            start=start,
            trial_index=0,
            seed=0,
            config=config.adapt,
            notes=notes,
            look_aside=lambda: executor.look_aside(robot),
        )
        truth = robot.sim.privileged_grasp_target()
        labels = robot.camera.labels_for  # type: ignore[attr-defined]
        assert view.target_frame is not None
        # I_s is the ready pose's last frame (the hook in view, as in BC's demos), the target the next
        # frame's, with the hook aside
        assert view.target_frame.seq == view.frame.seq + 1
        assert int((labels(view.target_frame) == LABELS["robot"]).sum()) == 0
    assert view.target is not None
    assert float(np.linalg.norm(np.subtract(view.target.p_base, truth.p_base))) < 0.05
    assert view.pose == start
    attempts = config.adapt.grasp_target_attempts
    assert len([n for n in notes if n.startswith("no grasp target in start frame")]) == attempts
    assert "the hook moved aside for another view" in notes


class _NoSteps:
    """A resetter the aside view must not need: any base step fails the test."""

    def return_to_start(self, goal: Pose2D) -> ResetReport:
        raise AssertionError(f"stepped to {goal}")


def _unguarded(phase: str, step: Callable[[], T], events: list[SafetyEvent]) -> T | None:
    return step()
