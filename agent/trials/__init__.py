"""Adaptation trials: the frozen trial record and the durable, browseable run folder that holds them."""

from agent.trials.record import (
    PhaseTiming,
    ResetReport,
    SampledAction,
    TrialRecord,
    TrialSummary,
    success_per_iteration,
)
from agent.trials.store import Recovery, RunManifest, RunState, TrialStore, UpdateRecord

__all__ = [
    "PhaseTiming",
    "Recovery",
    "ResetReport",
    "RunManifest",
    "RunState",
    "SampledAction",
    "TrialRecord",
    "TrialStore",
    "TrialSummary",
    "UpdateRecord",
    "success_per_iteration",
]
