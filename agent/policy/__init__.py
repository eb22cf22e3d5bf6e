"""The learner: pi_phi (primitive types) and pi_theta (grasp offset and parameters), BC and REINFORCE.

The adaptation loop needs `PolicyTrainer` (sample, train_bc, online_update), `OnlineTrial` and the
two config dataclasses; the losses and distributions are pure functions in their own modules. Names
load on first use, so reading the config (`owmm --help`, `owmm config check`) never imports torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from agent.policy.config import PolicyConfig, TrainerConfig

if TYPE_CHECKING:
    from agent.policy.checkpoints import CheckpointStore, read_checkpoint
    from agent.policy.dataset import OnlineTrial, load_demonstrations
    from agent.policy.policy import Policy, PolicySample
    from agent.policy.trainer import BCResult, PolicyTrainer, UpdateResult, UpdateStep

_HOMES = {
    "CheckpointStore": "checkpoints",
    "read_checkpoint": "checkpoints",
    "OnlineTrial": "dataset",
    "load_demonstrations": "dataset",
    "Policy": "policy",
    "PolicySample": "policy",
    "BCResult": "trainer",
    "PolicyTrainer": "trainer",
    "UpdateResult": "trainer",
    "UpdateStep": "trainer",
}

__all__ = [
    "BCResult",
    "CheckpointStore",
    "OnlineTrial",
    "Policy",
    "PolicyConfig",
    "PolicySample",
    "PolicyTrainer",
    "TrainerConfig",
    "UpdateResult",
    "UpdateStep",
    "load_demonstrations",
    "read_checkpoint",
]


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"agent.policy.{_HOMES[name]}"), name)
