"""The simulation oracle: the simulator's ground truth of whether the object was opened (privileged)."""

from __future__ import annotations

from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource
from agent.robot import SimulationAccess


class SimOracleRewardSource(RewardSource):
    """+1 when `sim.object_success()` says the object is open, else 0; only a simulator can give it."""

    name = "sim"

    def __init__(self, sim: SimulationAccess) -> None:
        self._sim = sim

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        opened = self._sim.object_success()
        return RewardOutcome(
            value=1 if opened else 0, source=self.name, reason="object open" if opened else "object not open"
        )
