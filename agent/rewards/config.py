"""The `[reward]` config table and the factory that turns it into a `RewardSource`."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Literal, TextIO

from agent.rewards.button import ButtonConfig, ButtonRewardSource
from agent.rewards.clip import ClipConfig, ClipRewardSource
from agent.rewards.interface import RewardError, RewardSource
from agent.rewards.oracle import SimOracleRewardSource
from agent.rewards.terminal import TerminalConfig, TerminalRewardSource
from agent.robot import SimulationAccess

RewardKind = Literal["button", "terminal", "clip", "sim"]


@dataclass(frozen=True, kw_only=True)
class RewardConfig:
    """`kind` picks the backend; each backend reads only its own sub-table."""

    kind: RewardKind = "sim"
    button: ButtonConfig = field(default_factory=ButtonConfig)
    terminal: TerminalConfig = field(default_factory=TerminalConfig)
    clip: ClipConfig = field(default_factory=ClipConfig)

    def __post_init__(self) -> None:
        if self.kind == "button" and not self.button.device:
            raise ValueError("kind = 'button' needs button.device (the input event node)")
        if self.kind == "clip" and self.clip.model_path is None:
            raise ValueError("kind = 'clip' needs clip.model_path (a local CLIP model folder)")


def make_reward_source(
    config: RewardConfig,
    *,
    sim: SimulationAccess | None = None,
    answers: TextIO | None = None,
    prompts: TextIO | None = None,
) -> RewardSource:
    """The configured source, not yet opened. `sim` is needed for "sim"; the terminal defaults to stdio."""
    if config.kind == "button":
        return ButtonRewardSource(config.button)
    if config.kind == "terminal":
        return TerminalRewardSource(
            config.terminal, answers=answers or sys.stdin, prompts=prompts or sys.stderr
        )
    if config.kind == "clip":
        return ClipRewardSource(config.clip)
    if sim is None:
        raise RewardError("reward kind 'sim' needs a simulated robot (robot.sim is None)")
    return SimOracleRewardSource(sim)
