"""Where the scripted close grasps the open object's handle (agent.loop.trial's close).

Three routes, tried in this order by `TrialSteps.close`: a slide's handle on the line it came out along
(`CloseTargets.on_line`), the handle segmented on the open object (`perceived`, refusing what cannot be
it), and a leaf's handle on the arc it swung along (`on_arc`). The line and the arc need no segmentation
of the open object: the depth shows the first surface on them (`GraspTargetSource.surface_on_line`).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from functools import partial

import numpy as np

from agent.camera.interface import RGBDFrame
from agent.loop.config import LoopConfig
from agent.loop.grasp import Guard
from agent.loop.protocols import GraspTargetSource, Resetter
from agent.perception.geometry import PerceptionError
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.handle_arc import handle_arc
from agent.trials.record import ClosePlan
from agent.types import RETRACE_SOURCE, GraspTarget, Pose2D, Vec3

log = logging.getLogger(__name__)

# A slide's close searches its handle's line from this far beyond where the hook let go (the depth's
# noise and the hook's play); the search itself is `GraspTargetSource.surface_on_line`.
SLIDE_SEARCH_BEYOND_M = 0.05
# A leaf's close searches its handle's arc from this far past where the hook let go (a leaf swings on
# after the release, by 0.3-0.5 rad for make demo's A1; or a closer pulls it back), in chords this long
# (`CloseTargets.on_arc`).
ARC_SOURCE = "arc"
ARC_SEARCH_BEYOND_RAD = 0.6
ARC_CHORD_RAD = 0.05


# The depth's "does it read closed?" searches the closed handle's normal line from this far out (an ajar
# pull leaf or drawer stands out along it) to this far in (an ajar push leaf stands back).
FRONT_LINE_OUT_M = 0.3
FRONT_LINE_IN_M = 0.2


def _in_base(here: Pose2D, normal: tuple[float, float]) -> Vec3:
    """A horizontal direction of the resetter's frame in the base frame of a base at `here`: R(yaw)ᵀ n."""
    c, s = math.cos(here.yaw), math.sin(here.yaw)
    nx, ny = normal
    return (c * nx + s * ny, -s * nx + c * ny, 0.0)


@dataclass(frozen=True, kw_only=True)
class CloseTargets:
    """The close's searches for the handle, on one robot; every motion runs through `guard` (the
    trial's: a trip stops the robot and lands in the events)."""

    robot: Robot
    resetter: Resetter
    grasp_targets: GraspTargetSource
    guard: Guard
    config: LoopConfig

    def _first_on_normal(
        self,
        closed: Vec3,
        normal: tuple[float, float],
        frame: RGBDFrame,
        here: Pose2D,
        *,
        outer_m: float,
        inner_m: float,
    ) -> tuple[Vec3, float] | None:
        """The first surface `frame`, seen from `here`, shows on the closed handle's normal line
        h(s) = h_closed + s n (level), marching in from s = `outer_m` to `inner_m`: the point in the
        base frame at `here`, and its s (m). None when nothing on the line reads as a surface."""
        nx, ny = normal

        def on_line(s_m: float) -> Vec3:
            return here.inverse().apply((closed[0] + s_m * nx, closed[1] + s_m * ny, closed[2]))

        outer = on_line(outer_m)
        hit = self.grasp_targets.surface_on_line(self.robot, frame, outer, on_line(inner_m))
        return None if hit is None else (hit, outer_m - math.dist(hit, outer))

    def front_on_normal(self, plan: ClosePlan, frame: RGBDFrame, seen_from: Pose2D) -> float | None:
        """s (m) of the first surface `frame`, seen from `seen_from`, shows on the closed handle's normal
        line h(s) = h_closed + s n, from s = FRONT_LINE_OUT_M in to -FRONT_LINE_IN_M: the handle or the
        front behind it while the object is closed. None without the plan's handle, or when nothing on
        the line reads as a surface."""
        closed, normal = plan.handle_closed, plan.handle_normal
        if closed is None or normal is None:
            return None
        found = self._first_on_normal(
            closed, normal, frame, seen_from, outer_m=FRONT_LINE_OUT_M, inner_m=-FRONT_LINE_IN_M
        )
        return None if found is None else found[1]

    def reads_closed(self, plan: ClosePlan, notes: list[str]) -> bool | None:
        """Whether a fresh frame from here shows the front where I_s showed it with the object closed
        (`plan.closed_front_m`), within `closed_check_tolerance_m`; None when either shows no surface."""
        if plan.closed_front_m is None:
            return None
        frame = self.robot.camera.async_read(self.config.frame_timeout_s)
        now = self.front_on_normal(plan, frame, self.resetter.current_pose())
        if now is None:
            notes.append("closed check: no surface on the handle's line in the depth")
            return None
        closed = abs(now - plan.closed_front_m) <= self.config.closed_check_tolerance_m
        notes.append(
            f"closed check: the front reads {now - plan.closed_front_m:+.3f} m from where I_s showed it:"
            f" {'closed' if closed else 'open'}"
        )
        return closed

    def on_line(
        self, plan: ClosePlan, seen: RGBDFrame, events: list[SafetyEvent], notes: list[str]
    ) -> GraspTarget | None:
        """A slide's handle, when the pull came straight out (`close_retrace_max_lateral`): the first
        surface the depth shows on the line the handle travels, h(s) = h_closed + s n, marching in from
        `SLIDE_SEARCH_BEYOND_M` past where the hook let go of it to `close_target_min_travel_m`; in
        `seen`, then from `close_look_back_m` further back (a drawer pulled out brings its handle too
        near the camera to see). A pull past the drawer's end stop lets the hook slip off there, so
        where it let go is only how far out the handle can be. None when the pull was not a slide's or
        nothing lies on the line: the perception route then looks for the handle."""
        cfg = self.config
        if cfg.close_retrace_max_lateral <= 0.0 or not plan.pulled_straight(
            cfg.close_retrace_max_lateral, cfg.close_target_min_travel_m
        ):
            return None
        released, closed, normal = plan.handle_released(), plan.handle_closed, plan.handle_normal
        if released is None or closed is None or normal is None:
            return None
        nx, ny = normal
        let_go_m = (released[0] - closed[0]) * nx + (released[1] - closed[1]) * ny  # s_released = Δ·n
        start = self.resetter.current_pose()
        views = [start] + (
            [start.compose(Pose2D(-cfg.close_look_back_m, 0.0, 0.0))] if cfg.close_look_back_m else []
        )
        for view, pose in enumerate(views):
            if view > 0:
                self.guard("close_look", partial(self.resetter.return_to_start, pose), events)
                seen = self.robot.camera.async_read(cfg.frame_timeout_s)
            here = self.resetter.current_pose()
            found = self._first_on_normal(  # a slide stays level
                closed,
                normal,
                seen,
                here,
                outer_m=let_go_m + SLIDE_SEARCH_BEYOND_M,
                inner_m=cfg.close_target_min_travel_m,
            )
            if found is not None:
                hit, out_m = found
                notes.append(
                    f"close: the handle came straight out (a slide): found on its line {out_m:.2f} m out"
                    f" (view {view}), where the hook let go {let_go_m:.2f} m out"
                )
                return GraspTarget(hit, _in_base(here, (nx, ny)), RETRACE_SOURCE)
        notes.append(
            f"close: the handle came straight out (a slide, let go {let_go_m:.2f} m out) but no surface"
            f" lies on its line in {len(views)} views: looking for it instead"
        )
        if len(views) > 1:  # back to where `seen` was taken: the perception route starts from its frame
            self.guard("close_look", partial(self.resetter.return_to_start, start), events)
        return None

    def on_arc(
        self, plan: ClosePlan, seen_from: Pose2D, events: list[SafetyEvent], notes: list[str]
    ) -> GraspTarget | None:
        """A leaf's handle on the arc it travels (`handle_arc`), when perception found none on the open
        object: the first surface the depth shows on the arc, marching in chords of `ARC_CHORD_RAD` from
        `ARC_SEARCH_BEYOND_RAD` past where the hook let go (a leaf swings on after the release) to
        `close_target_min_travel_m` along it; from `seen_from` (where I_f was seen), then from
        `close_look_back_m` behind it. None when the plan holds no leaf's arc or nothing lies on it."""
        cfg = self.config
        arc = handle_arc(plan)
        if arc is None:
            return None
        first, last = arc.released_rad + ARC_SEARCH_BEYOND_RAD, cfg.close_target_min_travel_m / arc.radius_m
        if first <= last:
            return None
        angles = np.linspace(first, last, max(2, math.ceil((first - last) / ARC_CHORD_RAD) + 1))
        back = (
            [seen_from.compose(Pose2D(-cfg.close_look_back_m, 0.0, 0.0))] if cfg.close_look_back_m > 0 else []
        )
        for view, pose in enumerate([seen_from, *back]):
            self.guard("close_look", partial(self.resetter.return_to_start, pose), events)
            frame = self.robot.camera.async_read(cfg.frame_timeout_s)
            here = self.resetter.current_pose()
            for from_rad, to_rad in itertools.pairwise(angles):
                a, b = here.inverse().apply(arc.point(from_rad)), here.inverse().apply(arc.point(to_rad))
                hit = self.grasp_targets.surface_on_line(self.robot, frame, a, b)
                if hit is None:
                    continue
                turned = from_rad + (to_rad - from_rad) * math.dist(hit, a) / max(math.dist(a, b), 1e-9)
                notes.append(
                    f"close: no handle seen on the open leaf; found on its arc (radius {arc.radius_m:.2f} m)"
                    f" turned {turned:.2f} rad (view {view}), where the hook let go at {arc.released_rad:.2f}"
                )
                return GraspTarget(hit, _in_base(here, arc.front_normal(turned)), ARC_SOURCE)
        notes.append(
            f"close: nothing on the leaf's arc (radius {arc.radius_m:.2f} m) in {len(back) + 1} views"
        )
        return None

    def perceived(
        self,
        seen: RGBDFrame,
        plan: ClosePlan,
        events: list[SafetyEvent],
        notes: list[str],
        *,
        look: bool = True,
    ) -> tuple[GraspTarget | None, str]:
        """The handle on the open object: from `seen` and fresh frames (`grasp_target_attempts` in all),
        then (`look`) from `close_look_back_m` further back and turned in place by each of
        `close_look_yaws_rad` (a drawer pulled out brings its handle too near the camera to see, a leaf
        that swung towards the robot can hold its handle out of the camera's view). A hinge is vertical
        and a drawer slides level, so a handle keeps its height as the object opens: a target further
        than `close_target_height_tolerance_m` from the height the hook held it at is something else (a
        frame, a wall) and is refused; so is one within `close_target_min_travel_m` of where the handle
        was closed, since the object is open (a cabinet's front behind a drawer pulled out)."""
        cfg = self.config
        frame, refusal = seen, ""
        here = self.resetter.current_pose()
        looks = [Pose2D(0.0, 0.0, 0.0)]
        if look:
            looks += [Pose2D(-cfg.close_look_back_m, 0.0, 0.0)] if cfg.close_look_back_m > 0.0 else []
            looks += [Pose2D(0.0, 0.0, yaw) for yaw in cfg.close_look_yaws_rad]
        for turn, step in enumerate(looks):
            if turn > 0:
                pose = here.compose(step)
                self.guard("close_look", partial(self.resetter.return_to_start, pose), events)
                notes.append(f"close: looking for the handle from {step.x:+.2f} m, {step.yaw:+.2f} rad")
                frame = self.robot.camera.async_read(cfg.frame_timeout_s)
            for attempt in range(cfg.grasp_target_attempts):
                if attempt > 0:
                    frame = self.robot.camera.async_read(cfg.frame_timeout_s)
                try:
                    target = self.grasp_targets.open_grasp_target(self.robot, frame)
                except PerceptionError as err:
                    refusal = str(err)
                else:
                    refusal = self.implausible(target, plan)
                    if not refusal:
                        return target, ""
                log.info("no close target (look %d, frame %d): %s", turn, attempt + 1, refusal)
        return None, refusal

    def implausible(self, target: GraspTarget, plan: ClosePlan) -> str:
        """Why `target` cannot be the handle of the open object, or "" when it can."""
        cfg = self.config
        off = abs(target.p_base[2] - plan.hook_closed[2])
        if off > cfg.close_target_height_tolerance_m:
            return (
                f"a handle {off:.2f} m off the height it was held at"
                f" (tolerance {cfg.close_target_height_tolerance_m:.2f} m)"
            )
        closed = plan.hook_closed_seen_from(self.resetter.current_pose())
        travel = math.hypot(target.p_base[0] - closed[0], target.p_base[1] - closed[1])
        if travel < cfg.close_target_min_travel_m:
            return f"a handle {travel:.2f} m from where it was closed: the object is open, that is not it"
        return ""
