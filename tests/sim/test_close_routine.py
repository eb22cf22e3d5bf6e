"""The scripted close in the simulator: the expert opens, the agent's own trial function closes, and the
joint state (not the routine's word) says whether the object is closed again."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.config import AgentConfig, load_config
from agent.loop import LoopConfig
from harness.experiments.closes import close_after_expert

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("object_id", ["A1", "B2", "C1", "D2", "gen:A:1001", "gen:D:1002"])
def test_the_scripted_close_shuts_what_the_expert_opened(object_id: str) -> None:
    trial = close_after_expert(object_id, seed=0, config=AgentConfig())  # privileged grasp targets
    assert trial.reward == 1, trial
    assert trial.opening > 0.1, trial
    assert (trial.method, trial.close_trips) == ("scripted", 0), trial
    assert trial.closed_after, trial


def test_the_close_finds_the_open_handle_by_perception() -> None:
    config = load_config(ROOT / "harness/experiments/perception.toml")
    trial = close_after_expert("A1", seed=1, config=config)
    assert trial.reward == 1, trial
    assert (trial.method, trial.closed_after) == ("scripted", True), trial


def test_sim_reset_puts_the_object_back_without_the_routine() -> None:
    config = AgentConfig(adapt=LoopConfig(close_routine="sim_reset"))
    trial = close_after_expert("C1", seed=0, config=config)
    assert (trial.reward, trial.method, trial.closed_after) == (1, "sim_reset", True), trial
