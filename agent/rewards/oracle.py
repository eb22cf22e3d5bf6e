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
        if request.question == "closed":
            closed = self._sim.object_closed()
            return RewardOutcome(
                value=1 if closed else 0,
                source=self.name,
                reason="object closed" if closed else "object open",
            )
        if request.question == "close_by_hand":
            return RewardOutcome(value=None, source=self.name, reason="the oracle has no hands")
        opened = self._sim.object_success()
        return RewardOutcome(
            value=1 if opened else 0, source=self.name, reason="object open" if opened else "object not open"
        )
