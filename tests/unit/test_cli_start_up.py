"""`owmm --help` and `owmm config check` stay light: they never import torch, filterpy or scipy; the
robot's process (`owmm adapt` on the hardware backend) never imports the simulator, the plotting, the
CLIP model's library, or what torch and scipy import for compiling and statistics."""

from __future__ import annotations

import subprocess
import sys

import pytest

import agent.policy
from agent.cli import main

pytestmark = pytest.mark.unit

PROBE = """
import contextlib, sys
from agent.cli import main
with contextlib.suppress(SystemExit):
    main(["--help"])
print(sorted(m for m in ("torch", "filterpy", "scipy") if m in sys.modules))
"""


def test_the_help_imports_no_learning_or_filter_library() -> None:
    # A fresh interpreter: this test process has imported them already.
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_every_name_agent_policy_exports_resolves() -> None:
    assert all(getattr(agent.policy, name) is not None for name in agent.policy.__all__)


# `owmm adapt --hardware-config ...` up to its first update: the parser for that command, the modules
# run_adapt and open_robot import, the fusion filter of the reset and one optimiser step.
ROBOT_PROBE = """
import sys
import torch
from agent.cli import build_parser
from agent.robot import load_robot_factory
build_parser(["--config", "agent.toml", "adapt", "--object", "door", "--hardware-config", "hw.toml"])
import agent.adapters, agent.hardware, agent.policy.checkpoints
load_robot_factory("hardware")
from agent.odometry.ekf import FusionConfig, OdometryFilter
OdometryFilter(FusionConfig())
from agent.policy.optimizers import EagerAdam
p = torch.nn.Parameter(torch.ones(2))
p.grad = torch.ones(2)
EagerAdam([p]).step()
print(sorted(m for m in sys.modules if m.split(".")[0] in NOT_ON_THE_ROBOT or m in NOT_ON_THE_ROBOT))
"""
NOT_ON_THE_ROBOT = (
    "pybullet",
    "matplotlib",
    "transformers",
    "harness",
    "calibration",
    "firmware_shims",
    "filterpy",
    "scipy.stats",
    "scipy.linalg",
    "torch._dynamo",
    "sympy",
)


def test_the_robot_process_imports_no_simulator_plotting_clip_or_compiler() -> None:
    probe = f"NOT_ON_THE_ROBOT = {NOT_ON_THE_ROBOT!r}\n{ROBOT_PROBE}"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_a_command_from_an_entry_point_is_still_found(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--help"])
    assert exit_info.value.code == 0
    assert "usage: owmm demo" in capsys.readouterr().out
