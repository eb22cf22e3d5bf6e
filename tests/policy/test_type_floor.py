"""The loop's widened search (`Policy.sample(widen=...)`) on a policy that is sure of its types."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch

from agent.policy import Policy
from agent.types import NO_WIDENING, PrimitiveType, Widening
from tests.policy.bandit import render, tiny_policy_config

pytestmark = pytest.mark.unit

SURE_LOGIT = 8.0  # p(OPEN) = e^8 / (e^8 + 2) = 0.9993 at each step, whatever the image


@pytest.fixture(scope="module")
def sure_policy() -> Policy:
    policy = Policy(tiny_policy_config(), seed=0)
    last = policy.network.classifier[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 0.0, SURE_LOGIT] * policy.config.num_primitives))
    return policy


IMAGE = render("drawer", np.random.default_rng(3))


def _first_types(policy: Policy, floor: float, draws: int) -> Counter[PrimitiveType]:
    return Counter(
        policy.sample(IMAGE, seed=k, widen=Widening(type_floor=floor)).types[0] for k in range(draws)
    )


def test_a_floor_of_zero_is_the_policys_own_draw(sure_policy: Policy) -> None:
    for k in range(20):
        assert sure_policy.sample(IMAGE, seed=k, widen=NO_WIDENING) == sure_policy.sample(IMAGE, seed=k)


def test_the_floor_draws_the_types_the_policy_is_sure_against(sure_policy: Policy) -> None:
    plain = _first_types(sure_policy, 0.0, 300)
    floored = _first_types(sure_policy, 0.6, 300)
    assert plain[PrimitiveType.OPEN] >= 298
    # each other type at 0.6 / 3 = 0.2 of the floored draws (60 of 300; 35 is 3.5 sigma below)
    assert all(floored[t] >= 35 for t in (PrimitiveType.UNLOCK, PrimitiveType.ROTATE)), floored


def test_the_log_probabilities_are_the_policys_not_the_floors(sure_policy: Policy) -> None:
    draws = [sure_policy.sample(IMAGE, seed=k, widen=Widening(type_floor=0.9)) for k in range(40)]
    rare = [s.log_prob_types for s in draws if s.types[0] != PrimitiveType.OPEN]
    assert rare
    # pi puts 1 / (e^8 + 2) on each: about -8 nats, where the floor's q gives at least log 0.3
    assert max(rare) < -7.0
    again = [sure_policy.sample(IMAGE, seed=k, widen=Widening(type_floor=0.9)) for k in range(40)]
    assert again == draws  # seeded: a resumed run draws the same


def test_a_sign_flip_reverses_the_primitives_directions_and_never_the_grasp(sure_policy: Policy) -> None:
    flips, draws = 0, 200
    for k in range(draws):
        own = sure_policy.sample(IMAGE, seed=k)
        wide = sure_policy.sample(IMAGE, seed=k, widen=Widening(sign_flip=0.3))
        assert wide.types == own.types
        assert wide.grasp_offset == own.grasp_offset
        assert [abs(p) for p in wide.params] == [abs(p) for p in own.params]
        flips += sum(a != b for a, b in zip(wide.params, own.params, strict=True))
    assert 0.2 * 2 * draws <= flips <= 0.4 * 2 * draws  # 0.3 of the 400 parameters, about 120


def test_a_direction_that_tripped_is_flipped_with_its_own_probability(sure_policy: Policy) -> None:
    # The sure policy draws OPEN, OPEN; a trip cut short step 0 with the sign it drew: that sign is
    # flipped with tripped_flip = 1, the other sign of step 0 and step 1 never (sign_flip 0).
    for k in range(40):
        own = sure_policy.sample(IMAGE, seed=k)
        sign = 1.0 if own.params[0] > 0 else -1.0
        tripped = Widening(tripped=((0, PrimitiveType.OPEN, sign),), tripped_flip=1.0)
        wide = sure_policy.sample(IMAGE, seed=k, widen=tripped)
        assert wide.types == own.types
        assert wide.params == (-own.params[0], own.params[1])
        other = Widening(tripped=((0, PrimitiveType.OPEN, -sign),), tripped_flip=1.0)
        assert sure_policy.sample(IMAGE, seed=k, widen=other).params == own.params


def test_a_lateral_flip_moves_the_grasp_to_the_handles_other_end_only(sure_policy: Policy) -> None:
    flips, draws = 0, 200
    for k in range(draws):
        own = sure_policy.sample(IMAGE, seed=k)
        wide = sure_policy.sample(IMAGE, seed=k, widen=Widening(grasp_lateral_flip=0.3))
        assert wide.types == own.types
        assert wide.params == own.params
        depth, lateral, height = wide.grasp_offset
        own_depth, own_lateral, own_height = own.grasp_offset
        assert (depth, abs(lateral), height) == (own_depth, abs(own_lateral), own_height)
        flips += lateral != own.grasp_offset[1]
        if lateral != own.grasp_offset[1]:  # the update learns from pi's own density at the flipped offset
            assert wide.log_prob_continuous != own.log_prob_continuous
    assert 0.2 * draws <= flips <= 0.4 * draws  # 0.3 of 200, about 60
    always = [sure_policy.sample(IMAGE, seed=k, widen=Widening(grasp_lateral_flip=1.0)) for k in range(20)]
    own_laterals = [sure_policy.sample(IMAGE, seed=k).grasp_offset[1] for k in range(20)]
    assert [w.grasp_offset[1] for w in always] == [-y for y in own_laterals]


def test_a_type_that_tripped_at_its_step_is_drawn_again_from_the_others(sure_policy: Policy) -> None:
    # The sure policy draws OPEN at both steps; a trip cut OPEN short at step 0: with 1 step 0 is never
    # OPEN (UNLOCK and ROTATE, each about half), step 1 is untouched; with 0.5 about half are redrawn.
    tripped = ((0, PrimitiveType.OPEN, 1.0),)
    always = [
        sure_policy.sample(IMAGE, seed=k, widen=Widening(tripped=tripped, tripped_type_avoid=1.0))
        for k in range(100)
    ]
    first = Counter(s.types[0] for s in always)
    assert first[PrimitiveType.OPEN] == 0
    assert 30 <= first[PrimitiveType.UNLOCK] <= 70
    assert all(s.types[1] is PrimitiveType.OPEN for s in always)
    assert max(s.log_prob_types for s in always) < -7.0  # pi's own log-probability of the drawn types
    half = [
        sure_policy.sample(IMAGE, seed=k, widen=Widening(tripped=tripped, tripped_type_avoid=0.5)).types[0]
        for k in range(200)
    ]
    assert 70 <= sum(t is not PrimitiveType.OPEN for t in half) <= 130
    both_signs = ((0, PrimitiveType.OPEN, 1.0), (0, PrimitiveType.OPEN, -1.0))
    half_again = [
        sure_policy.sample(IMAGE, seed=k, widen=Widening(tripped=both_signs, tripped_type_avoid=0.5)).types[0]
        for k in range(200)
    ]
    assert half_again == half  # tripped with both signs: still one redraw with 0.5, not two
    again = [
        sure_policy.sample(IMAGE, seed=k, widen=Widening(tripped=tripped, tripped_type_avoid=1.0))
        for k in range(100)
    ]
    assert again == always  # seeded: a resumed run draws the same
