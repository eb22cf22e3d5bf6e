"""Adaptation trials: the frozen trial record and the durable, browseable run folder that holds them."""

from agent.trials.record import (
    FAILED_REWARD_SOURCE,
    FailureKind,
    PhaseTiming,
    ResetReport,
    RewardCorrection,
    SampledAction,
    TrialFailure,
    TrialRecord,
    TrialSummary,
    first_success_trial,
    success_per_iteration,
)
from agent.trials.store import Recovery, RunManifest, RunState, TrialStore, UpdateRecord

__all__ = [
    "FAILED_REWARD_SOURCE",
    "FailureKind",
    "PhaseTiming",
    "Recovery",
    "ResetReport",
    "RewardCorrection",
    "RunManifest",
    "RunState",
    "SampledAction",
    "TrialFailure",
    "TrialRecord",
    "TrialStore",
    "TrialSummary",
    "UpdateRecord",
    "first_success_trial",
    "success_per_iteration",
]
