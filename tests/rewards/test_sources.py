"""The terminal prompt, the simulation oracle and the config-driven factory."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.config import from_mapping
from agent.errors import ConfigError
from agent.rewards import RewardConfig, RewardError, RewardRequest, make_reward_source
from agent.rewards.button import ButtonRewardSource
from agent.rewards.clip import ClipRewardSource
from agent.rewards.oracle import SimOracleRewardSource
from agent.rewards.terminal import TerminalConfig, TerminalRewardSource
from agent.safety import SafetyEvent
from agent.types import GraspTarget

pytestmark = pytest.mark.unit

REQUEST = RewardRequest(trial_index=7, object_id="drawer-d2", final_rgb=np.zeros((2, 2, 3), np.uint8))


def _terminal(text: str, attempts: int = 3) -> tuple[TerminalRewardSource, io.StringIO]:
    prompts = io.StringIO()
    source = TerminalRewardSource(
        TerminalConfig(attempts=attempts), answers=io.StringIO(text), prompts=prompts
    )
    return source.open(), prompts


@pytest.mark.parametrize(("typed", "value"), [("+1\n", 1), ("y\n", 1), ("0\n", 0), ("-1\n", -1)])
def test_terminal_reads_the_typed_reward(typed: str, value: int) -> None:
    source, _ = _terminal(typed)
    assert source.get_reward(REQUEST).value == value


def test_terminal_prompts_with_the_trial() -> None:
    source, prompts = _terminal("1\n")
    source.get_reward(REQUEST)
    assert "trial 7 (drawer-d2)" in prompts.getvalue()


def test_terminal_asks_again_after_an_unrecognised_answer() -> None:
    source, _ = _terminal("maybe\n0\n")
    assert source.get_reward(REQUEST).value == 0


def test_terminal_gives_no_reward_after_too_many_bad_answers() -> None:
    source, _ = _terminal("what\nhuh\n1\n", attempts=2)
    assert source.get_reward(REQUEST).value is None


def test_terminal_gives_no_reward_at_end_of_input() -> None:
    source, _ = _terminal("")
    outcome = source.get_reward(REQUEST)
    assert (outcome.value, outcome.reason) == (None, "input closed (EOF)")


class _Sim:
    def __init__(self, success: bool) -> None:
        self.success = success

    def object_success(self) -> bool:
        return self.success

    def object_closed(self) -> bool:
        return not self.success

    def privileged_grasp_target(self) -> GraspTarget:
        raise NotImplementedError

    def close_object(self) -> None:
        pass


@pytest.mark.parametrize(("opened", "value"), [(True, 0), (False, 1)])
def test_sim_oracle_answers_whether_the_object_is_closed(opened: bool, value: int) -> None:
    with SimOracleRewardSource(_Sim(opened)) as source:
        outcome = source.get_reward(replace(REQUEST, question="closed"))
    assert (outcome.value, outcome.source) == (value, "sim")


def test_the_safety_rule_is_for_the_reward_not_for_the_close_questions() -> None:
    trip = SafetyEvent(5, "joint current over threshold")
    with SimOracleRewardSource(_Sim(False)) as source:
        reward = source.get_reward(replace(REQUEST, safety_events=(trip,)))
        closed = source.get_reward(replace(REQUEST, safety_events=(trip,), question="closed"))
        by_hand = source.get_reward(replace(REQUEST, question="close_by_hand"))
    assert (reward.value, reward.source) == (-1, "safety")
    assert (closed.value, closed.source) == (1, "sim")
    assert by_hand.value is None  # the oracle cannot close anything: the loop's operator does


@pytest.mark.parametrize(("success", "value"), [(True, 1), (False, 0)])
def test_sim_oracle_reports_the_simulator_ground_truth(success: bool, value: int) -> None:
    with SimOracleRewardSource(_Sim(success)) as source:
        outcome = source.get_reward(REQUEST)
    assert (outcome.value, outcome.source) == (value, "sim")


def test_reward_config_picks_each_backend(tmp_path: Path) -> None:
    kinds = {
        "sim": SimOracleRewardSource,
        "terminal": TerminalRewardSource,
        "button": ButtonRewardSource,
        "clip": ClipRewardSource,
    }
    made = {}
    for kind in kinds:
        config = from_mapping(
            RewardConfig,
            {"kind": kind, "button": {"device": "/dev/input/event3"}, "clip": {"model_path": str(tmp_path)}},
        )
        made[kind] = type(make_reward_source(config, sim=_Sim(True), answers=io.StringIO()))
    assert made == kinds


def test_reward_config_rejects_a_button_without_a_device() -> None:
    with pytest.raises(ConfigError, match=r"button\.device"):
        from_mapping(RewardConfig, {"kind": "button"})


def test_reward_config_rejects_an_unknown_kind() -> None:
    with pytest.raises(ConfigError, match="kind"):
        from_mapping(RewardConfig, {"kind": "vibes"})


def test_sim_reward_without_a_simulator_is_a_reward_error() -> None:
    with pytest.raises(RewardError, match="simulated robot"):
        make_reward_source(RewardConfig(kind="sim"))


def test_a_reward_source_refuses_use_while_closed() -> None:
    source = SimOracleRewardSource(_Sim(True))
    with pytest.raises(RuntimeError, match="not open"):
        source.get_reward(REQUEST)
