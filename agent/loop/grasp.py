"""A trial's start frame and grasp target (from the start pose, then from fresh views a small step away),
and the simulator's privileged target (marked "privileged")."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Protocol, TypeVar

from agent.camera.interface import RGBDFrame
from agent.errors import ConfigError
from agent.loop.config import LoopConfig, view_pose_for
from agent.loop.protocols import GraspTargetSource, Resetter
from agent.perception.geometry import PerceptionError
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import ResetReport
from agent.types import GraspTarget, Pose2D, Vec3

log = logging.getLogger(__name__)

T = TypeVar("T")


class Guard(Protocol):
    """Runs one phase of robot motion so that a safety trip stops the robot, lands in `events` and is
    cleared (the loop's and the evaluation's own `_guarded`)."""

    def __call__(self, phase: str, step: Callable[[], T], events: list[SafetyEvent]) -> T | None: ...


@dataclass(frozen=True, kw_only=True)
class StartView:
    """What perception made of a trial's start: the frame it last looked at (the policy's I_s), the pose
    it looked from (the start pose, or a view step away from it), and the target, or None with the last
    refusal."""

    frame: RGBDFrame
    pose: Pose2D
    target: GraspTarget | None
    refusal: str = ""
    target_frame: RGBDFrame | None = None  # where perception found the target, when not in `frame`


def perceive_from_views(
    robot: Robot,
    targets: GraspTargetSource,
    resetter: Resetter,
    guard: Guard,
    *,
    start: Pose2D,
    trial_index: int,
    seed: int,
    config: LoopConfig,
    notes: list[str],
    look_aside: Callable[[], bool | None] | None = None,
) -> StartView:
    """I_s and its grasp target: `grasp_target_attempts` frames at `start`; if perception refuses every
    one (a bad view, speckle, a handle hidden behind the arm), first `look_aside` (the hook moved out of
    the camera's way, `PrimitiveExecutor.look_aside`; None from it: nothing moved, no such view) and as
    many frames from the same pose, whose target goes with the start pose's last frame as I_s; then up
    to `config.view_steps.views` fresh views from poses a seeded small step from `start`
    (`view_pose_for`), as many frames each. Every refusal is noted, and every refusal and the target
    found go to the robot's taps as events stamped with their frame (the flight recorder's
    `perception_refused` / `grasp_target`). Never raises a `PerceptionError`: after the last view the
    result has no target and the last refusal. Trips while stepping or looking aside are noted, not
    punished (the policy has not acted)."""
    looks = _Looks(robot, targets, config, notes)
    found = looks.frames(start, view=0, where="start frame {attempt}")
    if found is not None:
        return found
    if look_aside is not None:
        events: list[SafetyEvent] = []
        moved = guard("look_aside", look_aside, events)
        notes.extend(f"safety trip while moving the hook aside: {e.reason}" for e in events)
        if moved is not None or events:
            log.warning("no grasp target from %s: the hook moved aside for another view", start)
            notes.append("the hook moved aside for another view" + ("" if moved else ", short of its pose"))
            ready = looks.last
            found = looks.frames(start, view=0, where="frame {attempt} with the hook aside", aside=True)
            if found is not None and ready is not None:
                # The policy's I_s stays the start pose's frame, the hook where its demonstrations had it
                # (a drawer seen past the hook aside read as a lever door to BC); the target is the aside
                # frame's, from the same base pose.
                return dataclasses.replace(found, frame=ready.frame, target_frame=found.frame)
    for view in range(1, config.view_steps.views + 1):
        pose = view_pose_for(start, trial_index, view, seed, config.view_steps)
        log.warning("no grasp target from %s: stepping to %s for fresh view %d", start, pose, view)
        notes.append(f"fresh view {view}: stepping to {_pose_text(pose)}")
        events = []
        report = guard("view_step", partial(resetter.return_to_start, pose), events)
        notes.extend(f"safety trip while stepping for view {view}: {e.reason}" for e in events)
        if isinstance(report, ResetReport) and not report.ok:
            notes.append(f"view {view}: the step did not reach its pose ({report.detail})")
        found = looks.frames(pose, view=view, where=f"frame {{attempt}} of view {view}")
        if found is not None:
            return found
    if looks.last is None:  # grasp_target_attempts >= 1 (LoopConfig): every view left a refusal
        raise AssertionError("no frame was tried")
    return looks.last


@dataclass
class _Looks:
    """Frames tried for a grasp target, and the last refusal (the `StartView` when none is found)."""

    robot: Robot
    targets: GraspTargetSource
    config: LoopConfig
    notes: list[str]
    last: StartView | None = None

    def frames(self, pose: Pose2D, *, view: int, where: str, aside: bool = False) -> StartView | None:
        """`grasp_target_attempts` frames from `pose`: the first with a target, or None. `where` names
        each frame in the notes, with `{attempt}` for its number."""
        for attempt in range(1, self.config.grasp_target_attempts + 1):
            frame = self.robot.camera.async_read(self.config.frame_timeout_s)
            try:
                target = self.targets.grasp_target(self.robot, frame)
            except PerceptionError as err:
                refusal = str(err)
                # Recorded with the frame's stamp: a replay re-runs perception on that very frame.
                self.robot.taps.event(
                    frame.stamp_ns,
                    "perception_refused",
                    {"frame_seq": frame.seq, "view": view, "attempt": attempt, "error": refusal,
                     "hook_aside": aside},
                )  # fmt: skip
                text = where.format(attempt=attempt)
                log.warning("no grasp target in %s: %s", text, refusal)
                self.notes.append(f"no grasp target in {text}: {refusal}")
                self.last = StartView(frame=frame, pose=pose, target=None, refusal=refusal)
                continue
            self.robot.taps.event(
                frame.stamp_ns,
                "grasp_target",
                {"frame_seq": frame.seq, "view": view, "hook_aside": aside, **target._asdict()},
            )
            return StartView(frame=frame, pose=pose, target=target)
        return None


def _pose_text(pose: Pose2D) -> str:
    return f"x {pose.x:+.3f} m, y {pose.y:+.3f} m, yaw {pose.yaw:+.3f} rad"


class PrivilegedGraspTargets:
    """Asks `robot.sim` for the handle point from object geometry (simulation only, clearly marked)."""

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        if robot.sim is None:
            raise ConfigError("privileged grasp targets need a simulated robot (robot.sim is None)")
        target = robot.sim.privileged_grasp_target()
        return target if target.source == "privileged" else target._replace(source="privileged")

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return self.grasp_target(robot, frame)  # the geometry knows where the handle is, open or not

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        return self.grasp_target(robot, frame).p_base  # the handle itself, wherever the line is
