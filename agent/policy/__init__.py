"""The learner: pi_phi (primitive types) and pi_theta (grasp offset and parameters), BC and REINFORCE.

The adaptation loop needs `PolicyTrainer` (sample, train_bc, online_update), `OnlineTrial` and the
two config dataclasses; the losses and distributions are pure functions in their own modules.
"""

from agent.policy.checkpoints import CheckpointStore, read_checkpoint
from agent.policy.config import PolicyConfig, TrainerConfig
from agent.policy.dataset import OnlineTrial, load_demonstrations
from agent.policy.policy import Policy, PolicySample
from agent.policy.trainer import BCResult, PolicyTrainer, UpdateResult, UpdateStep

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
