"""`tripped_step`: which primitive a safety trip cut short, read from a trial's timings."""

from __future__ import annotations

import pytest

from agent.trials.record import PhaseTiming, SampledAction, TrippedStep, tripped_step
from agent.types import PrimitiveType

pytestmark = [pytest.mark.unit]

ACTION = SampledAction(
    types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
    grasp_offset=(0.0, 0.0, 0.0),
    params=(-0.99, 0.9),
    log_prob_types=0.0,
    log_prob_params=0.0,
    policy_version=0,
)


def _timings(*phases: str) -> tuple[PhaseTiming, ...]:
    return tuple(PhaseTiming(name, 1.0) for name in ("ready", "perceive", "sample", "execute", *phases))


def test_the_step_after_the_last_timed_one_is_the_one_that_tripped() -> None:
    # seed 112's A:1112000: a ccw UNLOCK against a cw lever, cut short 0.15 s in (grasp timed only)
    assert tripped_step(_timings("grasp", "release"), ACTION, True) == TrippedStep(
        0, PrimitiveType.UNLOCK, -1.0
    )
    assert tripped_step(_timings("grasp", "unlock", "release"), ACTION, True) == TrippedStep(
        1, PrimitiveType.OPEN, 1.0
    )


def test_no_trip_a_trip_in_the_grasp_or_after_every_step_names_no_step() -> None:
    assert tripped_step(_timings("grasp", "unlock", "open"), ACTION, False) is None
    assert tripped_step(_timings("release"), ACTION, True) is None  # in G(g): no grasp timing
    assert tripped_step(_timings("grasp", "unlock", "open", "release"), ACTION, True) is None
    assert tripped_step(_timings("grasp"), None, True) is None  # a failed trial has no action
