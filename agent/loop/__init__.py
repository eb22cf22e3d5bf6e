"""The adaptation loop (system.md, Algorithm) and the small Protocols of the pieces it drives."""

from agent.loop.config import LoopConfig, PerturbationConfig, ViewStepConfig, policy_rng, start_pose_for
from agent.loop.grasp import PrivilegedGraspTargets
from agent.loop.loop import (
    AdaptationLoop,
    ConsecutiveFailuresError,
    DeviceFaultStopError,
    LoopError,
    LoopProgress,
    LowDiskSpaceError,
    NonFiniteUpdateStopError,
    RunStoppedError,
    RunSummary,
    StopCause,
)
from agent.loop.protocols import ExecutionResult, Executor, GraspTargetSource, Policy, Resetter

__all__ = [
    "AdaptationLoop",
    "ConsecutiveFailuresError",
    "DeviceFaultStopError",
    "ExecutionResult",
    "Executor",
    "GraspTargetSource",
    "LoopConfig",
    "LoopError",
    "LoopProgress",
    "LowDiskSpaceError",
    "NonFiniteUpdateStopError",
    "PerturbationConfig",
    "Policy",
    "PrivilegedGraspTargets",
    "Resetter",
    "RunStoppedError",
    "RunSummary",
    "StopCause",
    "ViewStepConfig",
    "policy_rng",
    "start_pose_for",
]
