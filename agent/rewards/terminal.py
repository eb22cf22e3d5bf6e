"""A terminal reward prompt for development: the operator types the reward on an injectable stream."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TextIO

from agent.rewards.interface import RewardOutcome, RewardQuestion, RewardRequest, RewardSource

_ANSWERS = {"+1": 1, "1": 1, "+": 1, "y": 1, "yes": 1, "0": 0, "n": 0, "no": 0, "-1": -1, "-": -1}


@dataclass(frozen=True, kw_only=True)
class TerminalConfig:
    attempts: int = 3  # unrecognised answers before the trial gets no reward

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts = {self.attempts}: expected at least 1")


_PROMPTS: dict[RewardQuestion, str] = {
    "opened": "reward for trial {r.trial_index} ({r.object_id}) [+1 opened / 0 failed / -1 unsafe]: ",
    "closed": "after trial {r.trial_index}: is {r.object_id} closed? [+1 closed / 0 open]: ",
    "close_by_hand": "after trial {r.trial_index}: close {r.object_id} by hand, then type +1: ",
}


class TerminalRewardSource(RewardSource):
    """Reads `+1` / `0` / `-1` (or y / n / -) from `answers`; prompts on `prompts`. EOF gives no reward."""

    name = "terminal"

    def __init__(self, config: TerminalConfig, *, answers: TextIO, prompts: TextIO) -> None:
        self.config = config
        self._answers = answers
        self._prompts = prompts

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        for _ in range(self.config.attempts):
            self._prompts.write(_PROMPTS[request.question].format(r=request))
            self._prompts.flush()
            line = self._answers.readline()
            if not line:
                return RewardOutcome(value=None, source=self.name, reason="input closed (EOF)")
            answer = line.strip().lower()
            if answer in _ANSWERS:
                return RewardOutcome(value=_ANSWERS[answer], source=self.name, reason=f"typed {answer!r}")
            self._prompts.write(f"not understood: {answer!r}\n")
        return RewardOutcome(
            value=None, source=self.name, reason=f"no valid answer in {self.config.attempts} attempts"
        )
