"""`RewardSource`: one narrow base class for every reward backend (button, terminal, CLIP, sim oracle).

The base class owns the rule every backend shares: a trial with a safety trip earns -1, whatever the
backend would have said, and the backend is not asked. Backends fill `_get_reward`.
"""

from __future__ import annotations

import logging
from abc import abstractmethod
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from agent.errors import AgentError
from agent.lifecycle import Lifecycle
from agent.safety import SafetyEvent

log = logging.getLogger(__name__)

REWARD_VALUES: Final = (-1, 0, 1)
# What a reward source is asked (`RewardRequest.question`).
RewardQuestion = Literal["opened", "closed", "close_by_hand"]
SAFETY_SOURCE: Final = "safety"


class RewardError(AgentError):
    """A reward backend could not be set up (missing optional package, model folder, device)."""


@dataclass(frozen=True, kw_only=True)
class RewardRequest:
    """What a reward source may look at for one trial, and what it is asked (`question`).

    `final_rgb` is I_f (H x W x 3 uint8), taken from the start pose after the reset;
    `safety_events` are the trips of this trial (empty when none). Besides the reward ("opened": +1
    opened, 0 not, -1 unsafe), the close asks "closed" (+1: the object reads closed, 0: it does not)
    and "close_by_hand" (the operator closes it and answers with any reward key; no answer: None).
    """

    trial_index: int
    object_id: str
    final_rgb: npt.NDArray[np.uint8]
    safety_events: tuple[SafetyEvent, ...] = ()
    question: RewardQuestion = "opened"


@dataclass(frozen=True, kw_only=True)
class RewardOutcome:
    """The reward of one trial, or an explicit "no reward" with the reason (never an invented value).

    `source` names what gave the value: a backend name, or "safety" when a trip forced -1.
    `acknowledged` says how the device showed the operator that the answer was taken (e.g. the
    presenter's LED flashed); "" where it did not or cannot.
    """

    value: int | None
    source: str
    reason: str
    stamp_ns: int = 0
    acknowledged: str = ""

    def __post_init__(self) -> None:
        if self.value is not None and self.value not in REWARD_VALUES:
            raise ValueError(f"reward value {self.value!r}: expected one of {REWARD_VALUES} or None")
        if not self.source:
            raise ValueError("reward source name must not be empty")

    @property
    def has_reward(self) -> bool:
        return self.value is not None


class RewardSource(Lifecycle):
    """A source of trial rewards in {-1, 0, +1}; open it before use, close it after."""

    name: str = "reward"

    def get_reward(self, request: RewardRequest) -> RewardOutcome:
        """The reward for one trial: -1 from "safety" if the trial tripped, else the backend's answer."""
        self._require_open()
        if request.question == "opened" and request.safety_events:
            first = request.safety_events[0]
            log.info("trial %d: reward -1 (safety trip: %s)", request.trial_index, first.reason)
            return RewardOutcome(
                value=-1, source=SAFETY_SOURCE, reason=f"safety trip: {first.reason}", stamp_ns=first.stamp_ns
            )
        outcome = self._get_reward(request)
        if outcome.value is None:
            log.warning(
                "trial %d: no reward from %s (%s)", request.trial_index, outcome.source, outcome.reason
            )
        else:
            log.info("trial %d: reward %+d from %s", request.trial_index, outcome.value, outcome.source)
        return outcome

    @abstractmethod
    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        """Ask the backend; a failure to get an answer is a `RewardOutcome` with `value=None`."""
