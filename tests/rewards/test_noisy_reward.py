"""The seeded wrong-key operator (agent/rewards/noisy.py)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource
from agent.rewards.noisy import NoisyRewardSource, flips
from agent.safety import SafetyEvent

pytestmark = pytest.mark.unit


class _Truth(RewardSource):
    name = "truth"

    def __init__(self, value: int) -> None:
        self.value = value

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        return RewardOutcome(value=self.value, source=self.name, reason="truth")


def _request(index: int, **kw: object) -> RewardRequest:
    return RewardRequest(trial_index=index, object_id="A1", final_rgb=np.zeros((2, 2, 3), np.uint8), **kw)  # type: ignore[arg-type]


def test_flips_are_seeded_per_trial_and_near_their_rate() -> None:
    draws = [flips(3, k, 0.2) for k in range(4000)]
    assert draws == [flips(3, k, 0.2) for k in range(4000)]
    assert abs(sum(draws) / len(draws) - 0.2) < 0.03
    assert draws != [flips(4, k, 0.2) for k in range(4000)]
    assert not any(flips(3, k, 0.0) for k in range(100))


@pytest.mark.parametrize("truth", [0, 1])
def test_a_flipped_trial_swaps_success_and_failure(truth: int) -> None:
    with NoisyRewardSource(_Truth(truth), flip_probability=1.0, seed=0) as noisy:
        got = noisy.get_reward(_request(5))
    assert got.value == 1 - truth
    assert got.source == "truth+noise"
    assert noisy.flipped == [5]


def test_rewards_are_flipped_on_the_seeded_trials_only() -> None:
    with NoisyRewardSource(_Truth(1), flip_probability=0.3, seed=11) as noisy:
        values = [noisy.get_reward(_request(k)).value for k in range(50)]
    expected = [0 if flips(11, k, 0.3) else 1 for k in range(50)]
    assert values == expected
    assert 0 < values.count(0) < 50


def test_a_safety_trip_and_the_close_questions_are_never_flipped() -> None:
    with NoisyRewardSource(_Truth(1), flip_probability=1.0, seed=0) as noisy:
        trip = noisy.get_reward(_request(0, safety_events=(SafetyEvent(1, "joint current"),)))
        closed = noisy.get_reward(_request(1, question="closed"))
    assert trip.value == -1
    assert trip.source == "safety"
    assert closed.value == 1
    assert noisy.flipped == []


def test_the_wrapper_opens_and_closes_its_source() -> None:
    inner = _Truth(0)
    noisy = NoisyRewardSource(inner, flip_probability=0.1, seed=0)
    with noisy:
        assert inner.is_open
    assert not inner.is_open
    with pytest.raises(ValueError, match="flip_probability"):
        NoisyRewardSource(inner, flip_probability=1.5, seed=0)
