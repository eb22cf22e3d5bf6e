"""`OdometryResetter`: the adaptation loop's `Resetter` (agent/loop/protocols.py) over `ReturnToStart`.

The odom frame is where the base stood when the `FusedOdometry` was made; it does not survive an
agent restart, so after one the operator puts the robot back on its start mark (or the run restarts).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from agent.odometry.return_to_start import (
    ResetError,
    ResetResult,
    ReturnToStart,
    TrialStartBounds,
    TrialStartRefusedError,
    trial_may_start,
)
from agent.trials.record import ResetReport
from agent.types import Pose2D

if TYPE_CHECKING:
    from agent.loop.protocols import Resetter

log = logging.getLogger(__name__)


def report_of(result: ResetResult, *, ok: bool, detail: str = "") -> ResetReport:
    """A `ResetResult` as the trial record's `ResetReport` (covariance flattened row-major)."""
    covariance = tuple(float(v) for v in result.covariance.reshape(-1))
    return ResetReport(
        goal=result.goal, reached=result.estimate.pose, covariance=covariance, ok=ok, detail=detail
    )


class OdometryResetter:
    """Drives resets with `controller` and gates trials with `bounds`; failures become `ok=False` reports.

    A `SafetyTripError` is not caught: the loop handles trips itself (the base is stopped first).
    """

    def __init__(self, controller: ReturnToStart, bounds: TrialStartBounds) -> None:
        self.controller = controller
        self.bounds = bounds
        self._last_goal: Pose2D | None = None

    def current_pose(self) -> Pose2D:
        return self.controller.odometry.poll().pose

    def return_to_start(self, goal: Pose2D) -> ResetReport:
        self._last_goal = goal
        try:
            result = self.controller.reset(goal, self.bounds)
        except TrialStartRefusedError as err:
            log.warning("reset reached %s but the trial gate refused: %s", goal, err)
            return report_of(err.result, ok=False, detail=str(err))
        except ResetError as err:
            log.warning("reset to %s failed: %s", goal, err)
            return report_of(err.result, ok=False, detail=str(err))
        return report_of(result, ok=True)

    def trial_may_start(self) -> bool:
        """The gate on the estimate: its error from the last reset goal and its covariance.

        The base stands still here (commanded zero since the reset), so the estimate is the one at the
        newest measurement (`FusedOdometry.measured`), not a forecast over however late frames are read.
        """
        odometry = self.controller.odometry
        odometry.poll()
        estimate = odometry.measured()
        goal = self._last_goal if self._last_goal is not None else estimate.pose
        result = ResetResult(goal, estimate, estimate.pose.relative_to(goal), 0.0, 0)
        decision = trial_may_start(result, self.bounds)
        if not decision.allowed:
            log.info("trial may not start: %s", "; ".join(decision.reasons))
        return decision.allowed


if TYPE_CHECKING:

    def _conforms(resetter: OdometryResetter) -> Resetter:
        return resetter  # mypy checks OdometryResetter against the loop's protocol
