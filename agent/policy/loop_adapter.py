"""`LoopPolicy`: the trainer behind the adaptation loop's `Policy` protocol (agent/loop/protocols.py)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from agent.episodes import Episode
from agent.errors import DataError
from agent.policy.checkpoints import CheckpointStore
from agent.policy.dataset import OnlineTrial, at_policy_resolution
from agent.policy.policy import PolicySample
from agent.policy.trainer import PolicyTrainer
from agent.trials.record import SampledAction, TrialRecord
from agent.types import NO_WIDENING, Widening

if TYPE_CHECKING:
    from agent.loop.protocols import Policy as LoopProtocol


class LoopPolicy:
    """Samples with the loop's generator, updates on its trial records (with `offline_demos` as the BC
    term), and keeps the checkpoints in the folder the loop names (`policy-v00000.pt`, ...).

    The demonstrations are kept at the policy's input resolution (`at_policy_resolution`: the same
    tensors, a fraction of the memory of camera frames)."""

    def __init__(self, trainer: PolicyTrainer, offline_demos: Sequence[Episode]) -> None:
        self.trainer = trainer
        self.offline_demos = [at_policy_resolution(d, trainer.policy_config) for d in offline_demos]

    @property
    def version(self) -> int:
        return self.trainer.version

    def sample(
        self,
        image_rgb: npt.NDArray[np.uint8],
        image_depth_m: npt.NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        widen: Widening = NO_WIDENING,
    ) -> SampledAction:
        seed = int(rng.integers(0, 2**63 - 1))
        s = self.trainer.policy.sample(image_rgb, image_depth_m, seed=seed, widen=widen)
        return _action(s)

    def act_greedy(
        self, image_rgb: npt.NDArray[np.uint8], image_depth_m: npt.NDArray[np.float32] | None
    ) -> SampledAction:
        """The mode of every distribution (what the policy has learnt), for evaluation."""
        return _action(self.trainer.policy.act_deterministic(image_rgb, image_depth_m))

    def update(self, trials: Sequence[TrialRecord]) -> int:
        """One online update on the rewarded trials of an iteration; returns the new version. A failed
        trial (the loop could not run it) has no action and is not learnt from."""
        online = [
            OnlineTrial(
                image_rgb=t.start_rgb,
                image_depth_m=t.start_depth_m,
                types=t.action.types,
                grasp_offset=t.action.grasp_offset,
                params=t.action.params,
                reward=float(t.reward),
                tripped_step=t.tripped_step,
            )
            for t in trials
            if t.reward is not None and t.action is not None
        ]
        if not online:
            raise DataError("LoopPolicy.update: no trial has a reward")
        return self.trainer.online_update(online, self.offline_demos, save=False).version

    def save(self, folder: Path) -> None:
        """Write the current version into `folder`; a file of the same version (an update redone after a
        crash, deterministic given the same trials) is replaced atomically."""
        self.trainer.export(CheckpointStore(folder).path(self.version), overwrite=True)

    def load(self, folder: Path, version: int) -> None:
        path = CheckpointStore(folder).path(version)
        self.trainer.restore(path)
        if self.trainer.version != version:
            raise DataError(f"{path}: holds version {self.trainer.version}, expected {version}")


if TYPE_CHECKING:  # mypy checks that LoopPolicy satisfies the loop's protocol

    def _conforms(policy: LoopPolicy) -> LoopProtocol:
        return policy


def _action(s: PolicySample) -> SampledAction:
    """A policy's draw as the trial record keeps it (log-probabilities under their record names)."""
    return SampledAction(
        types=s.types,
        grasp_offset=s.grasp_offset,
        params=s.params,
        log_prob_types=s.log_prob_types,
        log_prob_params=s.log_prob_continuous,
        policy_version=s.policy_version,
    )
