"""A trial's start frame and grasp target, and the simulator's privileged target (marked "privileged")."""

from __future__ import annotations

import logging

from agent.camera.interface import RGBDFrame
from agent.errors import ConfigError
from agent.loop.protocols import GraspTargetSource
from agent.perception.geometry import PerceptionError
from agent.robot import Robot
from agent.types import GraspTarget

log = logging.getLogger(__name__)


def perceive_start(
    robot: Robot, targets: GraspTargetSource, *, attempts: int, frame_timeout_s: float, notes: list[str]
) -> tuple[RGBDFrame, GraspTarget]:
    """I_s and its grasp target. A refusal (a bad view, speckle) is retried on a fresh frame and noted in
    `notes`; the refusal of the last of `attempts` frames is raised (nothing has moved yet)."""
    for attempt in range(1, attempts + 1):
        frame = robot.camera.async_read(frame_timeout_s)
        try:
            target = targets.grasp_target(robot, frame)
        except PerceptionError as err:
            # Recorded with the frame's stamp: a replay re-runs perception on that very frame.
            robot.taps.event(
                frame.stamp_ns, "perception_refused", {"frame_seq": frame.seq, "error": str(err)}
            )
            if attempt == attempts:
                raise
            log.warning("no grasp target in start frame %d of %d: %s", attempt, attempts, err)
            notes.append(f"no grasp target in start frame {attempt}: {err}")
            continue
        robot.taps.event(frame.stamp_ns, "grasp_target", {"frame_seq": frame.seq, **target._asdict()})
        return frame, target
    raise AssertionError("unreachable: the last attempt returns or raises")


class PrivilegedGraspTargets:
    """Asks `robot.sim` for the handle point from object geometry (simulation only, clearly marked)."""

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        if robot.sim is None:
            raise ConfigError("privileged grasp targets need a simulated robot (robot.sim is None)")
        target = robot.sim.privileged_grasp_target()
        return target if target.source == "privileged" else target._replace(source="privileged")
