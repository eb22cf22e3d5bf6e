"""Which step of the action a safety trip cut short, read from the executor's phase timings."""

from __future__ import annotations

import dataclasses

import pytest

from agent.trials import PhaseTiming
from agent.trials.record import GRASP_PHASE, step_phase
from agent.types import PrimitiveType
from tests.trials.factory import make_record

pytestmark = pytest.mark.unit

LOOP_PHASES = (PhaseTiming("ready", 0.1), PhaseTiming("perceive", 0.1), PhaseTiming("execute", 3.0))


@pytest.mark.parametrize(
    ("finished", "step"),
    [
        ((), 0),  # tripped in the grasp
        ((GRASP_PHASE,), 1),  # in UNLOCK
        ((GRASP_PHASE, "unlock"), 2),  # in OPEN
        ((GRASP_PHASE, "unlock", "open"), None),  # every step finished: the trip came later
    ],
)
def test_the_tripped_step_counts_the_steps_that_finished(finished: tuple[str, ...], step: int | None) -> None:
    timings = (*LOOP_PHASES, *(PhaseTiming(p, 1.0) for p in finished), PhaseTiming("release", 1.0))
    record = dataclasses.replace(make_record(0, tripped=True), timings=timings)
    assert record.tripped_step == step


def test_a_trial_without_a_trip_has_no_tripped_step() -> None:
    record = dataclasses.replace(
        make_record(0, reward=0), timings=(*LOOP_PHASES, PhaseTiming(GRASP_PHASE, 1))
    )
    assert record.tripped_step is None


def test_step_phases_are_the_lower_case_primitive_names() -> None:
    assert [step_phase(k) for k in PrimitiveType] == ["unlock", "rotate", "open"]
