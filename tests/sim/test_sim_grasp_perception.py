"""Perception grasp targets on frames the harness renders now (its D435-level depth noise), through
harness/experiments/perception.toml as the adaptation loop and the reproduction wire it."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from agent.adapters import PerceptionGraspTargets, make_grasp_targets
from agent.cli import config_cmd
from agent.config import AgentConfig, load_config
from agent.loop import PrivilegedGraspTargets
from agent.perception.geometry import angle_between
from harness.experiments.simrobot import open_practice_robot
from harness.render import CameraModel

pytestmark = pytest.mark.sim

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "harness" / "experiments" / "perception.toml"


def _config() -> AgentConfig:
    config = load_config(CONFIG)
    assert config.grasp.calibration_path is not None
    grasp = dataclasses.replace(config.grasp, calibration_path=REPO / config.grasp.calibration_path)
    return dataclasses.replace(config, grasp=grasp)


def test_the_harness_depth_noise_is_a_d435s_at_640_by_480() -> None:
    # sigma_z = z^2 subpixel / (f baseline) with f = 320 px / tan(87 deg / 2) = 337.2 px
    model = CameraModel.d435_like(128)
    assert model.depth_focal_px == pytest.approx(337.21, abs=0.01)
    assert model.depth_noise_per_m2 == pytest.approx(0.0047, abs=0.0001)


def test_the_perception_config_file_passes_config_check(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # its calibration path is relative to the repository root
    assert config_cmd.run(argparse.Namespace(config=CONFIG, action="check", hardware_config=None)) == 0


def test_the_perception_config_selects_perception_targets() -> None:
    with open_practice_robot("A1", 0) as robot:
        assert isinstance(make_grasp_targets(robot, _config()), PerceptionGraspTargets)


def test_the_default_config_keeps_privileged_targets() -> None:
    with open_practice_robot("A1", 0) as robot:
        assert isinstance(make_grasp_targets(robot, AgentConfig()), PrivilegedGraspTargets)


# One object per category at a start pose where bench_sim_grasp finds the handle: measured there at
# 7-15 mm from the privileged point (the front face against the handle's visual centre) and within
# 2.8 deg; the bounds leave a margin for pybullet and BLAS builds.
@pytest.mark.parametrize("object_id", ["A1", "B1", "C2", "D1"])
def test_perception_finds_the_handle_on_a_rendered_test_object(object_id: str) -> None:
    config = _config()
    with open_practice_robot(object_id, 0) as robot:
        assert robot.sim is not None
        targets = make_grasp_targets(robot, config)
        target = targets.grasp_target(robot, robot.camera.async_read(config.adapt.frame_timeout_s))
        truth = robot.sim.privileged_grasp_target()
    assert target.source == "perception"
    assert np.linalg.norm(np.subtract(target.p_base, truth.p_base)) < 0.02
    assert math.degrees(angle_between(np.asarray(target.n_base), np.asarray(truth.n_base))) < 4.0
