"""Executes one primitive-space action open loop: grasp G(g), then M(C_1, c_1) .. M(C_N, c_N).

Only the `Arm`, `MobileBase` and `Clock` interfaces are used. A safety trip stops everything at once
(the safety monitor's stop hooks) and comes back as `ExecutionResult.safety_event`; nothing here leaves
the robot moving when it returns or raises.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from agent.base.command_history import CommandHistory
from agent.base.interface import REST_ANGULAR_SPEED, REST_LINEAR_SPEED
from agent.errors import SafetyTripError
from agent.loop.protocols import ExecutionResult, Resetter
from agent.primitives.config import PrimitiveConfig
from agent.primitives.control import ControlVector, control_vector, duration_s
from agent.primitives.geometry import approach_frame, arc_waypoints, quat_to_matrix, rotation_vector
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.handle_arc import handle_arc
from agent.trials.record import GRASP_PHASE, ClosePlan, PhaseTiming, SampledAction, step_phase
from agent.types import (
    RETRACE_SOURCE,
    ZERO_BODY_TWIST,
    BodyTwist,
    GraspTarget,
    Pose2D,
    PrimitiveType,
    Twist3D,
)

log = logging.getLogger(__name__)

# The hook's path while the base swings the leaf (the OPEN primitives) is kept a point every this much
# of its travel: a leaf's arc for the scripted close (`agent.trials.handle_arc`), some 50-80 points.
HOOK_PATH_SPACING_M = 0.01
# The hook's orientation at rest (ready and look poses): approaching straight ahead.
_FORWARD = approach_frame(np.array([1.0, 0.0, 0.0]))

Vec = npt.NDArray[np.float64]


class PrimitiveExecutor:
    """The `Executor` of the adaptation loop (agent.loop.protocols)."""

    def __init__(self, config: PrimitiveConfig | None = None) -> None:
        self.config = config or PrimitiveConfig()

    # ---- the loop's interface ----------------------------------------------------------------------

    def execute(self, robot: Robot, action: SampledAction, target: GraspTarget) -> ExecutionResult:
        """Grasp with offset `action.grasp_offset`, then run each primitive; a trip ends it early.

        The result says where the hook held the handle at the grasp (what the scripted close brings
        the handle back to)."""
        timings: list[PhaseTiming] = []
        notes: list[str] = []
        hook_at_grasp: tuple[float, float, float] | None = None
        hook_at_release: tuple[float, float, float] | None = None
        path: list[tuple[float, float, float]] = []
        tripped: SafetyEvent | None = None
        try:
            origin = robot.base.wheel_odometry().pose

            def hook_now() -> tuple[float, float, float]:  # in the base frame the execution started from
                return robot.base.wheel_odometry().pose.relative_to(origin).apply(self.hook_in_base(robot))

            def track() -> None:
                hook = hook_now()
                if not path or math.dist(hook, path[-1]) >= HOOK_PATH_SPACING_M:
                    path.append(hook)

            start = robot.clock.now_s()
            grasped = self.grasp(robot, target, action.grasp_offset)
            hook_at_grasp = hook_now()
            timings.append(PhaseTiming(GRASP_PHASE, robot.clock.now_s() - start))
            if not grasped:
                notes.append("grasp did not converge")
            self.run_steps(robot, action, timings, notes, track=track)
            hook_at_release = hook_now()
            if path:  # the base coasts on after its last command: the swing's end is the release's
                path.append(hook_at_release)
        except SafetyTripError:
            robot.stop_all()
            log.info("execution cut short by a safety trip")
            tripped = robot.safety.event
        finally:
            robot.stop_all()
        return ExecutionResult(
            safety_event=tripped,
            timings=tuple(timings),
            notes=tuple(notes),
            hook_at_grasp=hook_at_grasp,
            hook_at_release=hook_at_release,
            hook_path=tuple(path),
        )

    def run_steps(
        self,
        robot: Robot,
        action: SampledAction,
        timings: list[PhaseTiming],
        notes: list[str],
        *,
        track: Callable[[], None] | None = None,
    ) -> None:
        """The constrained primitives after the grasp: the action's own, in order. A subclass may choose
        each step as it goes (agent.policy.knn's closed-loop replay); a trip raises `SafetyTripError`.
        `track` runs once per control period that moves the base (the hook's path)."""
        for kind, c in zip(action.types, action.params, strict=True):
            start = robot.clock.now_s()
            self.run_primitive(robot, kind, c, track=track)
            timings.append(PhaseTiming(step_phase(kind), robot.clock.now_s() - start))

    def hook_in_base(self, robot: Robot) -> tuple[float, float, float]:
        """The hook's position in the mobile base frame: arm mount ⊕ the arm's reported TCP."""
        mx, my, mz, myaw = self.config.arm_mount
        pose = robot.arm.ee_pose()
        c, s = math.cos(myaw), math.sin(myaw)
        return (mx + c * pose.x - s * pose.y, my + s * pose.x + c * pose.y, mz + pose.z)

    def release(self, robot: Robot) -> None:
        """Open the hook, back off along the approach, and return the hook to its ready pose.

        Runs after a safety trip too (the caller resets the latch first); motion errors propagate.
        """
        cfg = self.config
        robot.arm.open_gripper()
        robot.clock.sleep(cfg.grasp_settle_s)
        pose = robot.arm.ee_pose()
        rot = quat_to_matrix(pose.qx, pose.qy, pose.qz, pose.qw)
        pos = np.array([pose.x, pose.y, pose.z])
        try:
            self._reach(robot, pos - rot[:, 2] * cfg.retract_distance, rot, timeout_s=2.0)
            self._reach(robot, np.asarray(cfg.ready_position), _FORWARD, timeout_s=cfg.arm_timeout_s)
        finally:
            robot.arm.stop()

    def look(self, robot: Robot) -> bool:
        """Move the hook out of the camera's view for I_s (`look_position`; nothing when unset).
        Whether the reach converged; the grasp starts from wherever the hook is."""
        position = self.config.look_position
        if position is None:
            return True
        return self._look_from(robot, position)

    def look_aside(self, robot: Robot) -> bool | None:
        """Move the hook to `refusal_look_position` for a view past the arm; None (nothing moved) when
        unset, else whether the reach converged."""
        position = self.config.refusal_look_position
        if position is None:
            return None
        return self._look_from(robot, position)

    def _look_from(self, robot: Robot, position: tuple[float, float, float]) -> bool:
        try:
            return self._reach(robot, np.asarray(position), _FORWARD, self.config.arm_timeout_s)
        finally:
            robot.arm.stop()

    def close_object(
        self, robot: Robot, plan: ClosePlan, target: GraspTarget, resetter: Resetter
    ) -> str | None:
        """The scripted close (system.md, Reset): grasp the handle where perception sees it now
        (`target`, from the pose the reward's I_f was taken at) with the offset that held it in the
        trial, drive the base until the hook is back where it held the handle while the object was
        closed (`plan.hook_closed`, in the resetter's frame), release. The hook's path is a straight
        line while the handle's is an arc, as in the open primitive: the hook's play takes up the
        difference. Returns None when every step converged, else which did not; the caller checks whether
        the object is closed. Safety trips come out as `SafetyTripError`, as from every motion."""
        cfg = self.config
        offset, deeper = self._close_offset(plan, target)
        # An open leaf stands turned by up to its full opening: the base turns that far to face it.
        grasped = self.grasp(robot, target, offset, base_timeout_s=cfg.close_base_timeout_s)
        here = resetter.current_pose()
        closed = plan.hook_closed_seen_from(here)
        # A hook held deeper on the handle is as much further in when the handle is back: k_c - d n.
        d = Pose2D(0.0, 0.0, here.yaw).inverse().apply((*deeper, 0.0))  # R(yaw)ᵀ d n
        closed = (closed[0] - d[0], closed[1] - d[1], closed[2])
        hook = self.hook_in_base(robot)
        # Driven in the base frame on wheel odometry with the heading kept (a turn with the hook on the
        # handle would wrench the leaf), no faster than the primitives open.
        start = robot.base.wheel_odometry().pose
        retraced = True
        for waypoint in self._drive_back_waypoints(plan, target, here, hook, closed):
            retraced = self._drive_to(
                robot,
                start.compose(Pose2D(waypoint[0] - hook[0], waypoint[1] - hook[1], 0.0)),
                speed=min(cfg.base_speed, cfg.open_max_speed),
                turn=False,
                timeout_s=cfg.close_base_timeout_s,
            )
            if not retraced:
                break
        self.release(robot)
        if not grasped:
            return "the re-grasp did not converge"
        if not retraced:
            return "the base did not bring the handle back to where it was closed"
        return None

    def _drive_back_waypoints(
        self,
        plan: ClosePlan,
        target: GraspTarget,
        here: Pose2D,
        hook: tuple[float, float, float],
        closed: tuple[float, float, float],
    ) -> list[tuple[float, float]]:
        """Where the hook is driven to in turn (base frame at `here`), ending at `closed`: a slide's one
        straight line; a leaf's chords of at most `close_leaf_chord_rad` round the hinge of
        `handle_arc` (`arc_waypoints`)."""
        chord = self.config.close_leaf_chord_rad
        arc = handle_arc(plan) if chord > 0.0 and target.source != RETRACE_SOURCE else None
        if arc is None:
            return [closed[:2]]
        cx, cy, _ = here.inverse().apply((*arc.centre, 0.0))
        return arc_waypoints((cx, cy), hook[:2], closed[:2], chord)

    def _close_offset(
        self, plan: ClosePlan, target: GraspTarget
    ) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """The grasp offset the close's re-grasp takes, and how much deeper than the trial's it holds the
        hook, d n (m, resetter frame; n the closed front's normal): g_x at least `close_slide_min_depth`
        on a slide's line target, else the trial's g and no change."""
        g = plan.grasp_offset
        floor = self.config.close_slide_min_depth
        if target.source != RETRACE_SOURCE or plan.handle_normal is None or g[0] >= floor:
            return g, (0.0, 0.0)
        d = (floor - g[0]) * self.config.grasp_offset_scale[0]
        nx, ny = plan.handle_normal
        return (floor, g[1], g[2]), (d * nx, d * ny)

    # ---- grasp G(g) ------------------------------------------------------------------------------------

    def grasp(
        self,
        robot: Robot,
        target: GraspTarget,
        offset: tuple[float, float, float],
        *,
        base_timeout_s: float | None = None,
    ) -> bool:
        """Align the base perpendicular to the door at the standoff, reach the handle point plus the
        scaled offset g, close the hook. Returns whether both servos converged. `base_timeout_s`
        bounds the alignment (default `base_timeout_s` of the config)."""
        cfg = self.config
        point, into, goal = self._standoff(target, offset)
        start = robot.base.wheel_odometry().pose
        aligned = self._drive_to(robot, start.compose(goal), timeout_s=base_timeout_s)
        # Where the point is now, from the base's own odometry.
        moved = robot.base.wheel_odometry().pose.relative_to(start)
        c, s = math.cos(moved.yaw), math.sin(moved.yaw)
        dx, dy = point[0] - moved.x, point[1] - moved.y
        local = np.array([c * dx + s * dy, -s * dx + c * dy, point[2]])
        into_local = np.array([c * into[0] + s * into[1], -s * into[0] + c * into[1], 0.0])
        mx, my, mz, myaw = cfg.arm_mount
        cm, sm = math.cos(myaw), math.sin(myaw)
        rel = local - np.array([mx, my, mz])
        in_arm = np.array([cm * rel[0] + sm * rel[1], -sm * rel[0] + cm * rel[1], rel[2]])
        a_arm = np.array(
            [cm * into_local[0] + sm * into_local[1], -sm * into_local[0] + cm * into_local[1], 0.0]
        )
        orientation = approach_frame(a_arm)
        robot.arm.open_gripper()
        reached = self._reach(robot, in_arm - a_arm * cfg.pregrasp_distance, orientation, cfg.arm_timeout_s)
        reached = self._reach(robot, in_arm, orientation, cfg.arm_timeout_s) and reached
        robot.arm.close_gripper()
        robot.clock.sleep(cfg.grasp_settle_s)
        return aligned and reached

    def face(
        self, robot: Robot, target: GraspTarget, offset: tuple[float, float, float], distance: float
    ) -> bool:
        """The base square to the door, `distance` from the handle point plus g (the grasp's alignment
        at another standoff): from where the camera saw it at the start, it sees it as it did then.
        Whether it converged."""
        _, _, goal = self._standoff(target, offset, distance)
        start = robot.base.wheel_odometry().pose
        return self._drive_to(robot, start.compose(goal), timeout_s=self.config.close_base_timeout_s)

    def grasp_point(
        self, target: GraspTarget, offset: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """Where G(g) puts the hook: the handle point of `target` plus the scaled offset g (door frame),
        in the base frame of `target` (what the operator's view shows while g is nudged)."""
        point = self._standoff(target, offset)[0]
        return (float(point[0]), float(point[1]), float(point[2]))

    def _standoff(
        self, target: GraspTarget, offset: tuple[float, float, float], distance: float | None = None
    ) -> tuple[Vec, Vec, Pose2D]:
        """The grasp point (handle point + g in the door frame), the direction into the door, and the base
        pose `distance` (default: the standoff) from it facing it, all in the base frame of `target`."""
        cfg = self.config
        standoff = cfg.standoff if distance is None else distance
        p = np.asarray(target.p_base, dtype=float)
        n = np.asarray(target.n_base, dtype=float)
        into = -np.array([n[0], n[1], 0.0])
        into /= np.linalg.norm(into) or 1.0
        left = np.array([-into[1], into[0], 0.0])
        g = np.clip(np.asarray(offset, dtype=float), -1.0, 1.0) * np.asarray(cfg.grasp_offset_scale)
        point = p + into * g[0] + left * g[1] + np.array([0.0, 0.0, g[2]])  # handle point + g (door frame)
        heading = math.atan2(into[1], into[0])
        goal = Pose2D(
            point[0] - math.cos(heading) * standoff, point[1] - math.sin(heading) * standoff, heading
        )
        return point, into, goal

    def _drive_to(
        self,
        robot: Robot,
        goal_odom: Pose2D,
        *,
        speed: float | None = None,
        turn: bool = True,
        timeout_s: float | None = None,
    ) -> bool:
        """Proportional servo of the base to `goal_odom` on its own wheel odometry.

        It translates and turns in turn, never both in one command: the Ranger drives one motion mode
        at a time, and crab mode drops the yaw rate (ranger-mini-2-can.md §4), so a combined command
        would never square the base to the door. Turning in place leaves the position where it is.
        `speed` caps the translation (default `base_speed`); `turn=False` leaves the heading as it is;
        `timeout_s` defaults to `base_timeout_s`.

        Feedback older than two control periods (read late by a loaded machine) is carried to now by the
        twists sent since (`CommandHistory`), and a goal reached on carried feedback counts only once a
        frame stamped after the stop shows the base at rest there; else the servo drives on from it.
        """
        cfg = self.config
        top_speed = cfg.base_speed if speed is None else speed
        deadline = robot.clock.now_s() + (cfg.base_timeout_s if timeout_s is None else timeout_s)
        # Feedback within two control periods is as fresh as the servo's own refresh (a 20 Hz base's frame
        # plus its read); older is late: a receive backlog.
        late_ns = round(2 * cfg.control_period_s * 1e9)
        sent = CommandHistory()

        def reached(pose: Pose2D) -> bool:
            err = goal_odom.relative_to(pose)
            return math.hypot(err.x, err.y) < cfg.base_tolerance and (
                not turn or abs(err.yaw) < cfg.base_tolerance
            )

        try:
            while robot.clock.now_s() < deadline:
                odom = robot.base.wheel_odometry()
                now_ns = robot.clock.now_ns()
                late = now_ns - odom.stamp_ns > late_ns
                pose = sent.carried(odom.pose, odom.stamp_ns, now_ns) if late else odom.pose
                if reached(pose):
                    if not late:
                        return True
                    at_rest = self._at_rest(robot, deadline)
                    if at_rest is not None and reached(at_rest):
                        return True
                    sent.clear()
                    continue
                err = goal_odom.relative_to(pose)
                distance = math.hypot(err.x, err.y)
                if distance >= cfg.base_tolerance:
                    v = min(top_speed, cfg.base_gain * distance)  # v = min(v_max, k·d)
                    command = BodyTwist(v * err.x / distance, v * err.y / distance, 0.0)
                else:
                    wz = max(-cfg.base_turn_rate, min(cfg.base_turn_rate, cfg.base_gain * err.yaw))
                    command = BodyTwist(0.0, 0.0, wz)
                sent.record(now_ns, robot.base.set_twist(command))
                robot.clock.sleep(cfg.control_period_s)
            log.debug("base alignment timed out")
            return False
        finally:
            robot.base.stop()

    def _at_rest(self, robot: Robot, deadline_s: float) -> Pose2D | None:
        """Command zero until a wheel frame stamped after the stop shows the base at rest; its pose, or
        None if none did by `deadline_s` (a standstill read from before the stop is where the base was,
        not where it stopped)."""
        cfg = self.config
        stopped_ns = robot.clock.now_ns()
        while robot.clock.now_s() < deadline_s:
            robot.base.set_twist(ZERO_BODY_TWIST)
            robot.clock.sleep(cfg.control_period_s)
            odom = robot.base.wheel_odometry()
            t = odom.twist
            if (
                odom.stamp_ns >= stopped_ns
                and math.hypot(t.vx, t.vy) < REST_LINEAR_SPEED
                and abs(t.wz) < REST_ANGULAR_SPEED
            ):
                return odom.pose
        return None

    def _reach(
        self, robot: Robot, position: Vec, orientation: npt.NDArray[np.float64], timeout_s: float
    ) -> bool:
        """Servo the hook to a pose in the arm base frame by end-effector velocity on `ee_pose()`."""
        cfg = self.config
        deadline = robot.clock.now_s() + timeout_s
        try:
            while robot.clock.now_s() < deadline:
                pose = robot.arm.ee_pose()
                e_pos = position - np.array([pose.x, pose.y, pose.z])
                e_rot = rotation_vector(orientation @ quat_to_matrix(pose.qx, pose.qy, pose.qz, pose.qw).T)
                if float(np.linalg.norm(e_pos)) < cfg.arm_tolerance and float(np.linalg.norm(e_rot)) < 0.01:
                    return True
                v = cfg.arm_gain * e_pos
                w = cfg.arm_gain * e_rot
                v *= min(1.0, cfg.arm_speed / (float(np.linalg.norm(v)) or 1.0))
                w *= min(1.0, cfg.arm_turn_rate / (float(np.linalg.norm(w)) or 1.0))
                robot.arm.set_ee_twist(Twist3D(*v, *w), frame="base", duration_s=2 * cfg.control_period_s)
                robot.clock.sleep(cfg.control_period_s)
            log.debug("arm reach timed out")
            return False
        finally:
            robot.arm.stop()

    # ---- constrained primitives ------------------------------------------------------------------

    def run_primitive(
        self, robot: Robot, kind: PrimitiveType, c: float, *, track: Callable[[], None] | None = None
    ) -> ControlVector:
        """Hold the control vector of (kind, c) for its configured duration, refreshing every period
        (and calling `track`, when given, after each refresh that moves the base: the leaf's swing).

        Raises `SafetyTripError` as soon as a trip is latched.
        """
        cfg = self.config
        vector = control_vector(kind, c, cfg)
        end = robot.clock.now_s() + duration_s(kind, cfg)
        try:
            while robot.clock.now_s() < end - 1e-9:
                robot.safety.require_clear()
                if vector.moves_arm():
                    pose = robot.arm.ee_pose()
                    rot = quat_to_matrix(pose.qx, pose.qy, pose.qz, pose.qw)
                    # Angular rates are about the tool's axes; send them in the arm base frame.
                    w = rot @ np.array([vector.v_roll, vector.v_pitch, vector.v_yaw])
                    robot.arm.set_ee_twist(
                        Twist3D(vector.v_x, vector.v_y, vector.v_z, *w),
                        frame="base",
                        duration_s=2 * cfg.control_period_s,
                    )
                if vector.moves_base():
                    robot.base.set_twist(BodyTwist(vector.V_x, vector.V_y, vector.V_omega))
                if track is not None and vector.moves_base():
                    track()
                robot.clock.sleep(min(cfg.control_period_s, max(0.0, end - robot.clock.now_s())))
            robot.safety.require_clear()
        finally:
            robot.arm.stop()
            robot.base.stop()
        return vector
