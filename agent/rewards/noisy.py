"""An operator who presses the wrong reward key now and then: a seeded wrapper of another source.

The paper's reward comes from a person; the reward-noise experiment (docs/experiments.md) asks how
adaptation fares when that person errs. Each "opened" answer of 0 or +1 is flipped (0 <-> +1) with
probability `flip_probability`, decided by a generator seeded with (seed, trial index), so a resumed
run sees the same presses. A safety trip stays -1 (the trip, not the operator, decides it), and the
close's questions ("closed", "close_by_hand") pass through unchanged: the noise is on the reward only.
"""

from __future__ import annotations

import numpy as np

from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource


def flips(seed: int, trial_index: int, flip_probability: float) -> bool:
    """Whether the operator presses the wrong key on trial `trial_index` (pure, seeded)."""
    return bool(np.random.default_rng([seed, trial_index, 0xF11B]).random() < flip_probability)


class NoisyRewardSource(RewardSource):
    """`inner`'s reward with 0 and +1 swapped on a seeded `flip_probability` of trials; opens and
    closes `inner` with itself."""

    def __init__(self, inner: RewardSource, *, flip_probability: float, seed: int) -> None:
        if not 0.0 <= flip_probability <= 1.0:
            raise ValueError(f"flip_probability = {flip_probability!r}: expected 0 .. 1")
        self.inner = inner
        self.flip_probability = flip_probability
        self.seed = seed
        self.name = f"{inner.name}+noise"
        self.flipped: list[int] = []  # trial indices whose reward was flipped

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        self.inner.close()

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        outcome = self.inner.get_reward(request)
        if request.question != "opened" or outcome.value not in (0, 1):
            return outcome
        if not flips(self.seed, request.trial_index, self.flip_probability):
            return outcome
        self.flipped.append(request.trial_index)
        assert outcome.value is not None
        return RewardOutcome(
            value=1 - outcome.value,
            source=self.name,
            reason=f"wrong key pressed (p = {self.flip_probability:g}); truth: {outcome.reason}",
            stamp_ns=outcome.stamp_ns,
        )
