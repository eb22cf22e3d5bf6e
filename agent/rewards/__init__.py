"""Trial rewards in {-1, 0, +1}: one `RewardSource` interface, backends chosen by `[reward]` config."""

from agent.rewards.config import RewardConfig, RewardKind, make_reward_source
from agent.rewards.interface import (
    REWARD_VALUES,
    SAFETY_SOURCE,
    RewardError,
    RewardOutcome,
    RewardRequest,
    RewardSource,
)

__all__ = [
    "REWARD_VALUES",
    "SAFETY_SOURCE",
    "RewardConfig",
    "RewardError",
    "RewardKind",
    "RewardOutcome",
    "RewardRequest",
    "RewardSource",
    "make_reward_source",
]
