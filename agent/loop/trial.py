"""One trial, in one place: perceive, sample, execute, release, reset, reward and close.

`TrialSteps` holds the pieces a trial drives and runs them the same way for the adaptation loop (which
learns from the result) and for the evaluation (which does not). Every phase runs guarded: a safety trip
stops arm and base, is recorded and cleared, and the trial goes on to its release and reset.

The close (system.md, Reset) follows the reward, when the object may be open (+1, or a trip cut the
trial short): the executor's scripted close, from the plan the execution left; then the object must
read closed (simulation: its joint state; the robot: the reward source asked "is it closed?" on a fresh
frame). When it does not, the operator is asked to close it by hand and confirm (the reward button;
the harness's simulated operator puts it back and says so). Only an object still open after
`operator_close_requests` requests stops the run (`ObjectLeftOpenError`): the next trial never starts in
front of an open object.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial
from typing import TypeVar

from agent.camera.interface import RGBDFrame
from agent.errors import ConfigError, OperatorNeededError, SafetyTripError
from agent.loop.close_targets import CloseTargets
from agent.loop.config import LoopConfig
from agent.loop.grasp import perceive_from_views
from agent.loop.protocols import ExecutionResult, Executor, GraspTargetSource, Resetter
from agent.rewards.interface import RewardOutcome, RewardQuestion, RewardRequest, RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import (
    CloseMethod,
    ClosePlan,
    CloseReport,
    FailureKind,
    PhaseTiming,
    ResetReport,
    SampledAction,
)
from agent.types import RETRACE_SOURCE, GraspTarget, Pose2D

log = logging.getLogger(__name__)

T = TypeVar("T")

CLOSE_PHASE = "close"


class ObjectLeftOpenError(OperatorNeededError):
    """The object still reads open after the scripted close and every request to the operator: the
    next trial would start in front of an open object, so the run stops (exit 2) for a person."""


@dataclass(frozen=True)
class NotRun:
    """A trial that could not run: why, the last frame it saw (for the record), and where it was."""

    kind: FailureKind
    reason: str
    frame: RGBDFrame
    start_pose: Pose2D
    reset: ResetReport | None = None


@dataclass(frozen=True, kw_only=True)
class TrialRun:
    """What a trial that ran did, up to its reward and close."""

    frame: RGBDFrame  # I_s
    target: GraspTarget
    start_pose: Pose2D  # where I_s was seen, and the reset went back to
    action: SampledAction
    events: tuple[SafetyEvent, ...]
    reset: ResetReport | None
    final: RGBDFrame  # I_f
    outcome: RewardOutcome
    close: CloseReport | None
    close_plan: ClosePlan | None


class TrialSteps:
    """The phases of a trial on one robot and object, shared by the loop and the evaluation.

    `pending_notes` collects what happened outside a trial (between trials, while getting ready) for the
    next trial's record. `on_phase(name, trials_done)` is called as each phase begins.
    """

    def __init__(
        self,
        *,
        robot: Robot,
        executor: Executor,
        resetter: Resetter,
        grasp_targets: GraspTargetSource,
        reward_source: RewardSource,
        object_id: str,
        config: LoopConfig,
        on_phase: Callable[[str, int], None] | None = None,
    ) -> None:
        if config.close_routine == "sim_reset" and robot.sim is None:
            raise ConfigError('[adapt] close_routine = "sim_reset" needs the simulated robot')
        self.robot = robot
        self.executor = executor
        self.resetter = resetter
        self.grasp_targets = grasp_targets
        self.reward_source = reward_source
        self.object_id = object_id
        self.config = config
        self.on_phase = on_phase
        self.trials_done = 0
        self.pending_notes: list[str] = []

    # ---- one trial

    def run(
        self,
        *,
        index: int,
        start_pose: Pose2D,
        notes: list[str],
        timings: list[PhaseTiming],
        sample: Callable[[RGBDFrame], SampledAction],
        before_motion: Callable[[SampledAction], None] = lambda _: None,
    ) -> TrialRun | NotRun:
        """Perceive (fresh views when refused), sample, execute, release, return to where I_s was seen,
        capture I_f, get the reward, and close the object when it may be open. `before_motion` runs once
        the action is drawn, before anything moves (the loop marks the trial in flight there)."""
        clock = self.robot.clock
        events: list[SafetyEvent] = []
        looked: list[SafetyEvent] = []  # the policy has not acted: a trip here is noted, not punished
        self.guarded("look", lambda: self.executor.look(self.robot), looked)
        notes.extend(f"safety trip while moving the hook out of view: {e.reason}" for e in looked)
        self.phase("perceive")
        with timed(timings, "perceive", clock.now_ns):
            view = perceive_from_views(
                self.robot,
                self.grasp_targets,
                self.resetter,
                self.guarded,
                start=start_pose,
                trial_index=index,
                seed=self.config.seed,
                config=self.config,
                notes=notes,
                look_aside=lambda: self.executor.look_aside(self.robot),
            )
        frame, target = view.frame, view.target
        if target is None:
            return NotRun(
                kind="no_grasp_target",
                reason=f"no grasp target from {self.config.view_steps.views + 1} poses: {view.refusal}",
                frame=frame,
                start_pose=view.pose,
            )
        start_pose = view.pose
        with timed(timings, "sample", clock.now_ns):
            action = sample(frame)
        before_motion(action)
        executed_from = self.resetter.current_pose()
        with timed(timings, "execute", clock.now_ns):
            result = self.guarded(
                "execute", lambda: self.executor.execute(self.robot, action, target), events
            )
        plan: ClosePlan | None = None
        if isinstance(result, ExecutionResult):
            timings.extend(result.timings)
            notes.extend(result.notes)
            if result.safety_event is not None and result.safety_event not in events:
                self.robot.stop_all()  # the executor saw a trip the monitor did not latch
                events.append(result.safety_event)
            if result.hook_at_grasp is not None:
                plan = close_plan(
                    executed_from,
                    result.hook_at_grasp,
                    action.grasp_offset,
                    target,
                    hook_at_release=result.hook_at_release,
                    hook_path=result.hook_path,
                )
                if self.robot.sim is None and self.config.closed_check == "depth":
                    # I_s, the object closed, is the depth's reference for reading it closed again (the
                    # simulator reads its joint state instead).
                    front = self.close_targets.front_on_normal(plan, frame, executed_from)
                    plan = replace(plan, closed_front_m=front)
        if events:
            notes.append(f"ended early by a safety trip: {events[0].reason}")
        with timed(timings, "release", clock.now_ns):
            self.guarded("release", lambda: self.executor.release(self.robot), events)
        with timed(timings, "return_to_start", clock.now_ns):
            reset = self.return_to(start_pose, events, notes)
        with timed(timings, "capture_final", clock.now_ns):
            final = self.robot.camera.async_read(self.config.frame_timeout_s)
        # Which frame is I_f, the reward's input (a replay scores it again); the close reads more after it.
        self.robot.taps.event(final.stamp_ns, "final_frame", {"frame_seq": final.seq})
        self.phase("reward")
        with timed(timings, "reward", clock.now_ns):
            outcome = self.reward_source.get_reward(
                RewardRequest(
                    trial_index=index,
                    object_id=self.object_id,
                    final_rgb=final.rgb,
                    safety_events=tuple(events),
                )
            )
        self.answered("opened", outcome)
        close: CloseReport | None = None
        # A success is open; a trip, or a hook that moved, may have left it open or not: it is asked first.
        ajar = not events and self.may_be_ajar(outcome.value, plan)
        if ajar:
            notes.append("the hook moved the handle without a success: asked whether the object reads closed")
        if (self.should_close(outcome.value, tripped=bool(events)) or ajar) and (
            outcome.value == 1 or not self.object_closed(index, plan, notes)
        ):
            with timed(timings, CLOSE_PHASE, clock.now_ns):
                close = self.close(index, plan, final, notes)
        return TrialRun(
            frame=frame,
            target=target,
            start_pose=start_pose,
            action=action,
            events=tuple(events),
            reset=reset,
            final=final,
            outcome=outcome,
            close=close,
            close_plan=plan,
        )

    def should_close(self, reward: int | None, *, tripped: bool) -> bool:
        """Whether the object may be open after a trial: it opened (+1), or a trip cut the trial short."""
        cfg = self.config
        return (cfg.close_on_success and reward == 1) or (cfg.close_after_trip and tripped)

    def may_be_ajar(self, reward: int | None, plan: ClosePlan | None) -> bool:
        """Whether a trial without a success may have left the object ajar: its hook ended at least
        `ajar_hook_travel_m` (horizontally) from where it grasped the handle."""
        cfg = self.config
        if not cfg.close_when_ajar or reward == 1 or plan is None or plan.hook_released is None:
            return False
        return math.dist(plan.hook_closed[:2], plan.hook_released[:2]) >= cfg.ajar_hook_travel_m

    # ---- the close

    @property
    def close_targets(self) -> CloseTargets:
        """The close's handle searches on this robot, with the trial's current grasp-target source."""
        return CloseTargets(
            robot=self.robot,
            resetter=self.resetter,
            grasp_targets=self.grasp_targets,
            guard=self.guarded,
            config=self.config,
        )

    def close(self, index: int, plan: ClosePlan | None, seen: RGBDFrame, notes: list[str]) -> CloseReport:
        """Close the object: the scripted close, then the operator while it reads open. `seen` is the
        newest frame from where the robot stands (I_f), in which perception looks for the handle."""
        clock = self.robot.clock
        began = clock.now_s()
        events: list[SafetyEvent] = []
        if self.config.close_routine == "sim_reset":
            assert self.robot.sim is not None
            self.robot.sim.close_object()
            notes.append('closed by the simulator\'s reset ([adapt] close_routine = "sim_reset")')
            return CloseReport(method="sim_reset", scripted_ok=None, duration_s=clock.now_s() - began)
        scripted_ok: bool | None = None
        detail = ""
        if plan is None:
            detail = "the trial never closed the hook on the handle: nothing to retrace"
        else:
            seen_from = self.resetter.current_pose()
            target, refusal = self.close_targets.on_line(plan, seen, events, notes), ""
            if target is None:
                target, refusal = self.close_targets.perceived(seen, plan, events, notes)
            if target is not None and target.source != RETRACE_SOURCE:
                # Seen obliquely, a turned leaf's handle point is off by 10 cm and more (issue 21: C2):
                # face the leaf first from as far as at the start, then look again, square on.
                target, refusal = self._faced(target, plan, events, notes)
            if target is None and self.config.close_arc_search:
                target = self.close_targets.on_arc(plan, seen_from, events, notes)
                if target is not None and self.config.close_arc_face:
                    # The arc meets the leaf's face a few cm short of a handle that stands out of it:
                    # face it and look, square on; the arc again from there when perception sees none.
                    sighted, sighted_from = target, self.resetter.current_pose()
                    faced, refusal = self._faced(target, plan, events, notes)
                    here = self.resetter.current_pose()
                    target = faced or self.close_targets.on_arc(plan, here, events, notes)
                    if target is None and self.config.close_arc_unfaced_fallback and not events:
                        target = self._back_to_sighting(sighted, sighted_from, events, notes)
            if target is None:
                detail = f"no grasp target on the open object: {refusal}"
            else:
                why = self.guarded(
                    CLOSE_PHASE,
                    lambda: self.executor.close_object(self.robot, plan, target, self.resetter),
                    events,
                )
                if events:  # the hook may still be on the handle
                    self.guarded("release", lambda: self.executor.release(self.robot), events)
                scripted_ok = self.object_closed(index, plan, notes)
                if events:
                    detail = f"safety trip during the close: {events[0].reason}"
                elif why:
                    detail = why
                elif not scripted_ok:
                    detail = "the routine ran to its end but the object reads open"

        def report(method: CloseMethod, operator_requests: int = 0) -> CloseReport:
            return CloseReport(
                method=method,
                scripted_ok=scripted_ok,
                detail=detail,
                duration_s=clock.now_s() - began,
                safety_events=tuple(events),
                operator_requests=operator_requests,
            )

        if scripted_ok:
            if detail:
                notes.append(f"closed by the scripted routine ({detail})")
            return report("scripted")
        log.warning(
            "trial %d: the scripted close did not close the object (%s): asking the operator", index, detail
        )
        for request in range(1, self.config.operator_close_requests + 1):
            self.phase("operator_close")
            if self._operator_closes(index) and self.object_closed(index, confirmed=True):
                notes.append(f"closed by the operator after the scripted close failed: {detail}")
                return report("operator", request)
        self.robot.stop_all()
        raise ObjectLeftOpenError(
            f"object left open: after trial {index} the scripted close failed ({detail}) and the operator"
            f" did not close {self.object_id} in {self.config.operator_close_requests} requests"
            " ([adapt] operator_close_requests): close it, then resume"
        )

    def _back_to_sighting(
        self, sighted: GraspTarget, sighted_from: Pose2D, events: list[SafetyEvent], notes: list[str]
    ) -> GraspTarget | None:
        """The arc's point as first seen (`close_arc_unfaced_fallback`): back to `sighted_from`, where
        its base-frame point holds, or None when the drive tripped."""
        self.guarded("close_look", partial(self.resetter.return_to_start, sighted_from), events)
        if events:
            return None
        notes.append(
            "close: neither the faced look nor the arc from there found the handle: back to"
            " where the arc's point was seen, to grasp it"
        )
        return sighted

    def _faced(
        self, target: GraspTarget, plan: ClosePlan, events: list[SafetyEvent], notes: list[str]
    ) -> tuple[GraspTarget | None, str]:
        """Face `target` from the start's view distance, then perception's target from there (one
        look, no steps), or None and why not."""
        face = partial(self.executor.face, self.robot, target, plan.grasp_offset, plan.view_distance)
        self.guarded("close_face", face, events)
        frame = self.robot.camera.async_read(self.config.frame_timeout_s)
        return self.close_targets.perceived(frame, plan, events, notes, look=False)

    def object_closed(
        self,
        index: int,
        plan: ClosePlan | None = None,
        notes: list[str] | None = None,
        *,
        confirmed: bool = False,
    ) -> bool:
        """Whether the object reads closed: in simulation its joint state; on the robot the operator's
        confirmation itself, the depth against I_s's (`closed_check = "depth"`, with the trial's `plan`)
        where it shows a surface, else the reward source's answer to "is it closed?" on a fresh frame."""
        if self.robot.sim is not None:
            return self.robot.sim.object_closed()
        if confirmed:
            return True
        if plan is not None and self.config.closed_check == "depth":
            closed = self.close_targets.reads_closed(plan, notes if notes is not None else [])
            if closed is not None:
                return closed
        return self._ask(index, "closed").value == 1

    def _operator_closes(self, index: int) -> bool:
        """Ask the operator to close the object by hand and confirm; whether they did. In simulation the
        harness's operator puts the object back."""
        if self.robot.sim is not None:
            log.warning("trial %d: the simulated operator closes %s", index, self.object_id)
            self.robot.sim.close_object()
            return True
        return self._ask(index, "close_by_hand").value is not None

    def _ask(self, index: int, question: RewardQuestion) -> RewardOutcome:
        frame = self.robot.camera.async_read(self.config.frame_timeout_s)
        outcome = self.reward_source.get_reward(
            RewardRequest(trial_index=index, object_id=self.object_id, final_rgb=frame.rgb, question=question)
        )
        self.answered(question, outcome)
        return outcome

    def answered(self, question: RewardQuestion, outcome: RewardOutcome) -> None:
        """Tell the taps (the console's "press received") what the reward source answered, and how the
        device acknowledged it, as soon as it did (the trial's record comes after the close)."""
        self.robot.taps.event(
            self.robot.clock.now_ns(),
            "reward_answer",
            {"question": question, "value": outcome.value, "source": outcome.source,
             "acknowledged": outcome.acknowledged},
        )  # fmt: skip

    # ---- getting ready and resets

    def ready_at(self, start_pose: Pose2D) -> NotRun | None:
        """Make sure a trial may start: localised, and no trip latched. None when it may; else why not,
        with a frame for the failed trial's record."""
        self.clear_latched_trip("before the trial")
        events: list[SafetyEvent] = []
        report: ResetReport | None = None
        if not self.resetter.trial_may_start():
            log.warning("trial may not start yet (localisation); returning to the start pose again")
            report = self.reset(
                start_pose, events, self.pending_notes, done=lambda _: self.resetter.trial_may_start()
            )
        self.pending_notes.extend(f"safety trip while getting ready: {e.reason}" for e in events)
        if self.resetter.trial_may_start():
            return None
        detail = "" if report is None or not report.detail else f" (last reset: {report.detail})"
        return NotRun(
            kind="not_ready",
            reason=f"the robot could not be made ready at {start_pose} in {self.config.reset_attempts} tries"
            + detail,
            frame=self.robot.camera.async_read(self.config.frame_timeout_s),
            start_pose=start_pose,
            reset=report,
        )

    def return_to(self, goal: Pose2D, events: list[SafetyEvent], notes: list[str]) -> ResetReport | None:
        return self.reset(goal, events, notes, done=lambda got: isinstance(got, ResetReport) and got.ok)

    def reset(
        self,
        goal: Pose2D,
        events: list[SafetyEvent],
        notes: list[str],
        *,
        done: Callable[[ResetReport | None], bool],
    ) -> ResetReport | None:
        """Up to `reset_attempts` resets to `goal`, until `done` says so; the last report. After
        `reset_trips_before_arm_backoff` resets in a row cut short by a trip, the arm backs off to its
        ready pose (the executor's release) before the base moves again: a hook still caught on the
        handle, or an arm still out, trips every base motion on joint current."""
        report: ResetReport | None = None
        tripped_in_a_row = 0
        for attempt in range(1, self.config.reset_attempts + 1):
            if tripped_in_a_row >= self.config.reset_trips_before_arm_backoff:
                log.warning("%d resets in a row tripped: backing the arm off first", tripped_in_a_row)
                notes.append(f"the arm backed off to its ready pose after {tripped_in_a_row} resets tripped")
                self.guarded("back_off", lambda: self.executor.release(self.robot), events)
                tripped_in_a_row = 0
            before = len(events)
            got = self.guarded("return_to_start", lambda: self.resetter.return_to_start(goal), events)
            tripped_in_a_row = tripped_in_a_row + 1 if len(events) > before else 0
            if isinstance(got, ResetReport):
                report = got
            if done(got):
                return report
            log.warning(
                "return to start, attempt %d of %d, did not succeed", attempt, self.config.reset_attempts
            )
        return report

    def drive_to_next(self, next_start: Pose2D | None) -> None:
        """Drive to the next (perturbed) start pose, if any; what happened goes to the next trial."""
        if next_start is None:
            return
        events: list[SafetyEvent] = []
        notes: list[str] = []
        self.return_to(next_start, events, notes)
        self.pending_notes.extend(f"safety trip between trials: {e.reason}" for e in events)
        self.pending_notes.extend(f"between trials: {note}" for note in notes)

    def guarded(self, phase: str, step: Callable[[], T], events: list[SafetyEvent] | None = None) -> T | None:
        """Run one phase; a safety trip stops arm and base, is recorded, and is cleared so the robot can
        be reset. Any other failure stops everything and goes on up (the run can be resumed)."""
        raised: SafetyTripError | None = None
        self.phase(phase)
        try:
            result = step()
        except SafetyTripError as err:
            result, raised = None, err
        except BaseException:
            self.robot.stop_all()
            raise
        event = self.robot.safety.event
        if event is None and raised is not None:  # a trip raised without the monitor's latch: still a trip
            event = SafetyEvent(self.robot.clock.now_ns(), f"{phase}: {raised}")
        if event is not None:
            log.warning("safety trip during %s: %s", phase, event.reason)
            self.robot.stop_all()
            if events is not None and event not in events:
                events.append(event)
            if self.robot.safety.tripped:
                self.robot.safety.reset()
        return result

    def phase(self, name: str) -> None:
        if self.on_phase is not None:
            self.on_phase(name, self.trials_done)

    def clear_latched_trip(self, when: str) -> None:
        event = self.robot.safety.event
        if event is not None:
            log.warning("clearing a safety trip latched %s: %s", when, event.reason)
            self.pending_notes.append(f"safety trip latched {when}: {event.reason}")
            self.robot.stop_all()
            self.robot.safety.reset()


def close_plan(
    executed_from: Pose2D,
    hook_at_grasp: tuple[float, float, float],
    grasp_offset: tuple[float, float, float],
    seen: GraspTarget,
    *,
    hook_at_release: tuple[float, float, float] | None = None,
    hook_path: Sequence[tuple[float, float, float]] = (),
) -> ClosePlan:
    """The close's plan: the hook's grasp point, where it let go and its path between (each given in
    the base frame the execution started from), in the resetter's frame; the offset that held it; the
    handle and its front's normal as seen at the start (`seen`, the start's grasp target), and how far
    away."""
    c, s = math.cos(executed_from.yaw), math.sin(executed_from.yaw)
    nx, ny = seen.n_base[0], seen.n_base[1]
    norm = math.hypot(nx, ny)
    return ClosePlan(
        hook_closed=executed_from.apply(hook_at_grasp),
        grasp_offset=grasp_offset,
        view_distance=max(0.1, math.hypot(seen.p_base[0], seen.p_base[1])),
        handle_closed=executed_from.apply(seen.p_base),
        handle_normal=((c * nx - s * ny) / norm, (s * nx + c * ny) / norm) if norm > 0.0 else None,
        hook_released=None if hook_at_release is None else executed_from.apply(hook_at_release),
        hook_path=tuple(executed_from.apply(point) for point in hook_path),
    )


@contextmanager
def timed(timings: list[PhaseTiming], phase: str, now_ns: Callable[[], int]) -> Iterator[None]:
    began = now_ns()
    try:
        yield
    finally:
        timings.append(PhaseTiming(phase, (now_ns() - began) * 1e-9))
