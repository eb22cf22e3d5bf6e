"""Names of the online objective's options, free of torch so that a config can be read without it."""

from __future__ import annotations

from typing import Literal

RewardBaseline = Literal["none", "batch_mean", "batch_normalise"]
# Which of a safety-tripped trial's sampled actions its R = -1 is credited to (TrainerConfig).
TripCredit = Literal["joint", "executed", "tripped_step"]

__all__ = ["RewardBaseline", "TripCredit"]
