"""`AdaptationLoop`: practise on one object and improve (system.md, Algorithm), resumable after a crash.

Per trial: capture I_s; sample C, g, c; execute (ended early by a safety trip); release; return to the
start pose; capture I_f; get the reward (-1 on any trip); commit the record; then, between trials,
close the object if the reward was +1 or a trip cut the trial short, and drive to the next, perturbed,
start pose. After each iteration's rollouts: one policy update, committed as checkpoint, update
record, state. An update that went NaN or inf is refused by the policy: no checkpoint, an update
record that says why, and the run goes on at the previous version or stops (`on_non_finite_update`).

One trial's trouble does not stop the run: a start where perception refuses every frame is looked at
again from a few poses a small step away, a reset is retried (the arm backing off to its ready pose
after resets in a row that tripped), and a trial still without a grasp target or a ready robot is
recorded as failed (reward 0, the reason in the record) before the next one. Only a device fault, an
operator stop or `max_consecutive_failed_trials` failed trials in a row stop a run (`RunStoppedError`,
whose `cause` and message say which); a data error (the run folder, the policy) stops it as before.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, TypeVar

import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.errors import (
    AgentError,
    DataError,
    DeviceError,
    NonFiniteUpdateError,
    OperatorNeededError,
    SafetyTripError,
)
from agent.loop.config import LoopConfig, policy_rng, start_pose_for
from agent.loop.deploy import deployed_version
from agent.loop.grasp import perceive_from_views
from agent.loop.protocols import ExecutionResult, Executor, GraspTargetSource, Policy, Resetter
from agent.rewards.interface import RewardRequest, RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import (
    FAILED_REWARD_SOURCE,
    FailureKind,
    PhaseTiming,
    ResetReport,
    TrialFailure,
    TrialRecord,
    success_per_iteration,
)
from agent.trials.store import RunManifest, RunState, TrialStore, UpdateRecord
from agent.types import Pose2D

log = logging.getLogger(__name__)

T = TypeVar("T")


class LoopError(AgentError):
    """The loop cannot go on (a run that stopped: `RunStoppedError`); resumable."""


# What stopped a run before its last trial (`RunStoppedError.cause`).
StopCause = Literal["device_fault", "operator_stop", "consecutive_failures", "non_finite_update"]


class RunStoppedError(LoopError):
    """A run stopped before its last trial, and why: `cause`, also the message's first words. A device
    fault comes as `DeviceFaultStopError` (a `DeviceError` too); an operator stop is not wrapped (the
    `KeyboardInterrupt` or `SystemExit` goes on as it came, with a note saying so)."""

    def __init__(self, message: str, *, cause: StopCause) -> None:
        super().__init__(message)
        self.cause: StopCause = cause


class ConsecutiveFailuresError(RunStoppedError, OperatorNeededError):
    """`max_consecutive_failed_trials` trials in a row could not run: the service does not restart
    into the same trouble (exit 2), a person looks first."""

    def __init__(self, message: str) -> None:
        super().__init__(message, cause="consecutive_failures")


class NonFiniteUpdateStopError(RunStoppedError, OperatorNeededError):
    """A policy update went NaN or inf under `on_non_finite_update = "stop"`: it was refused (nothing
    written), and rerunning it gives the same result, so the service does not restart (exit 2)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, cause="non_finite_update")


class DeviceFaultStopError(RunStoppedError, DeviceError):
    """A device fault stopped the run; the device's own error is `__cause__`."""

    def __init__(self, message: str) -> None:
        super().__init__(message, cause="device_fault")


@dataclass(frozen=True)
class _Failure:
    """Why a trial could not run, the last frame it saw (for the record), and where it was."""

    kind: FailureKind
    reason: str
    frame: RGBDFrame
    start_pose: Pose2D
    reset: ResetReport | None = None


@dataclass(frozen=True, kw_only=True)
class LoopProgress:
    """Sent after every committed trial. Rates count rewarded trials only (a trial without a reward
    is neither a success nor a failure)."""

    trial_number: int  # 1-based
    total_trials: int
    iteration: int
    rollout: int
    reward: int | None
    reward_source: str
    successes: int
    rewarded: int
    iteration_successes: int
    iteration_rewarded: int
    policy_version: int

    @property
    def success_rate(self) -> float:
        return self.successes / self.rewarded if self.rewarded else 0.0


@dataclass(frozen=True, kw_only=True)
class RunSummary:
    """Success per iteration (successes, rewarded trials), the policy version at the end and the one
    the run hands on (`LoopConfig.deploy`)."""

    run_id: str
    trials: int
    per_iteration: tuple[tuple[int, int], ...]
    policy_version: int
    deployed_version: int
    resumed: bool


class AdaptationLoop:
    """Runs (or resumes) one adaptation run on one object into `run_dir`.

    The robot, the policy, the executor, the resetter, the grasp-target source and the reward source
    are given already open; the loop opens and closes nothing but the run folder.
    """

    def __init__(
        self,
        *,
        robot: Robot,
        policy: Policy,
        executor: Executor,
        resetter: Resetter,
        grasp_targets: GraspTargetSource,
        reward_source: RewardSource,
        run_dir: Path,
        object_id: str,
        config: LoopConfig,
        reward_kind: str | None = None,
        on_progress: Callable[[LoopProgress], None] | None = None,
        on_phase: Callable[[str, int], None] | None = None,
    ) -> None:
        self.robot = robot
        self.policy = policy
        self.executor = executor
        self.resetter = resetter
        self.grasp_targets = grasp_targets
        self.reward_source = reward_source
        self.run_dir = run_dir
        self.object_id = object_id
        self.config = config
        self.reward_kind = reward_kind or reward_source.name
        self.on_progress = on_progress
        # Called as each phase begins, with the number of trials committed: the loop's own progress
        # (the service's STATUS= and WATCHDOG=1), so a phase that hangs stops the calls.
        self.on_phase = on_phase
        self._trials_done = 0
        self._pending_notes: list[str] = []

    # ---- the run

    def run(self) -> RunSummary:
        """Run or resume the run to its end. Raises `RunStoppedError` (its `cause` and message say
        which) for a device fault (`DeviceFaultStopError`) or too many failed trials in a row; an operator
        stop (`KeyboardInterrupt`, `SystemExit`) goes on unwrapped with a note; a `DataError` (run
        folder, policy) as itself. Every one leaves the robot stopped and the run resumable."""
        store, resumed = self._open_store()
        try:
            return self._run(store, resumed)
        except RunStoppedError:
            raise
        except DeviceError as err:
            where = self._where(store)
            log.error("run %s stopped by a device fault %s: %s", store.manifest.run_id, where, err)
            raise DeviceFaultStopError(
                f"device fault: run {store.manifest.run_id} stopped {where}: {err}"
            ) from err
        except BaseException as err:
            if not isinstance(err, Exception):  # KeyboardInterrupt, SystemExit: the operator (or a signal)
                where = self._where(store)
                log.error("run %s stopped by the operator %s", store.manifest.run_id, where)
                err.add_note(f"operator stop: run {store.manifest.run_id} stopped {where}")
            raise

    def _run(self, store: TrialStore, resumed: bool) -> RunSummary:
        recovery = store.recover()
        state = recovery.state
        self._trials_done = state.trials_done
        per = self.config.rollouts_per_iteration
        if resumed:
            store.verify()  # every record read back before the robot moves
            self.policy.load(store.checkpoint_dir, state.policy_version)
            if (
                state.updates_done < self.config.iterations
                and state.trials_done == (state.updates_done + 1) * per
            ):
                # An update is due: it runs before the robot moves, so one that stops the run stops here.
                state = self._update(store, state)
            elif state.updates_done > 0 and state.trials_done == state.updates_done * per:
                last = store.updates()[-1]
                if last.refused is not None:
                    self._note_refused(last.iteration, last.from_version, last.refused)
            if state.updates_done < self.config.iterations:
                self._prepare_resume(store, state, recovery.lost_trial)
        if self.policy.version != state.policy_version:
            raise DataError(f"policy is at version {self.policy.version}, the run at {state.policy_version}")
        while state.updates_done < self.config.iterations:
            if state.trials_done == (state.updates_done + 1) * per:
                state = self._update(store, state)
                continue
            state = self._trial(store, state)
        return self._summary(store, state, resumed)

    @staticmethod
    def _where(store: TrialStore) -> str:
        """Where a run stopped, for the message: the trial it was at (from the records on disk)."""
        try:
            return f"at trial {len(store.trial_indices()) + 1} of {store.manifest.total_trials}"
        except OSError:
            return "(trial unknown)"

    def _open_store(self) -> tuple[TrialStore, bool]:
        if TrialStore.exists(self.run_dir):
            store = TrialStore.open_existing(self.run_dir)
            stored = store.manifest
            expected = self._manifest(stored.initial_policy_version, stored.nominal_start_pose)
            if stored.reward_kind != expected.reward_kind:
                log.warning(
                    "run %s was started with reward %r and goes on with %r (each trial records its source)",
                    stored.run_id,
                    stored.reward_kind,
                    expected.reward_kind,
                )
                expected = replace(expected, reward_kind=stored.reward_kind)
            if stored != expected:
                raise DataError(
                    f"{self.run_dir}: the run there is {stored}, not {expected}: "
                    "resume with the same settings or choose another folder"
                )
            log.info("resuming run %s in %s", store.manifest.run_id, self.run_dir)
            return store, True
        manifest = self._manifest(self.policy.version, self.resetter.current_pose())
        # The initial checkpoint goes first: a folder is a run only once its manifest exists.
        checkpoints = self.run_dir / "checkpoints"
        checkpoints.mkdir(parents=True, exist_ok=True)
        self.policy.save(checkpoints)
        return TrialStore.create(self.run_dir, manifest), False

    def _manifest(self, initial_version: int, nominal: Pose2D) -> RunManifest:
        return RunManifest(
            run_id=self.run_dir.name,
            object_id=self.object_id,
            iterations=self.config.iterations,
            rollouts_per_iteration=self.config.rollouts_per_iteration,
            seed=self.config.seed,
            reward_kind=self.reward_kind,
            initial_policy_version=initial_version,
            nominal_start_pose=nominal,
        )

    def _prepare_resume(self, store: TrialStore, state: RunState, lost_trial: int | None) -> None:
        """Put the robot and the object back where the next trial expects them."""
        self.robot.stop_all()
        self._clear_latched_trip("resume")
        close = False
        if lost_trial is not None:
            log.warning(
                "trial %d was in flight when the run stopped: it is not counted and runs again", lost_trial
            )
            self._pending_notes.append(
                f"trial {lost_trial} was lost in flight before this one; the robot was reset"
            )
            events: list[SafetyEvent] = []
            self._guarded("release", lambda: self.executor.release(self.robot), events)
            self._pending_notes.extend(f"safety trip while resuming: {e.reason}" for e in events)
            close = self.config.close_after_lost_trial
        elif state.trials_done > 0:
            last = store.summary(state.trials_done - 1)
            close = self._should_close(last.reward, tripped=last.safety_trips > 0)
        self._between_trials(close, state.next_start_pose)

    def _should_close(self, reward: int | None, *, tripped: bool) -> bool:
        """Whether the object may be open after a trial: it opened (+1), or a trip cut the trial short."""
        cfg = self.config
        return (cfg.close_on_success and reward == 1) or (cfg.close_after_trip and tripped)

    # ---- one trial

    def _trial(self, store: TrialStore, state: RunState) -> RunState:
        per = self.config.rollouts_per_iteration
        index = self._trials_done = state.trials_done
        iteration, rollout = divmod(index, per)
        start_pose = state.next_start_pose
        clock = self.robot.clock
        started_ns = clock.now_ns()
        timings: list[PhaseTiming] = []
        events: list[SafetyEvent] = []
        self.robot.taps.trial_started(
            run_dir=self.run_dir, run_id=store.manifest.run_id, trial_index=index, stamp_ns=started_ns
        )
        try:
            with _timed(timings, "ready", clock.now_ns):
                not_ready = self._ready_at(start_pose)
            notes, self._pending_notes = list(self._pending_notes), []
            if not_ready is not None:
                return self._failed(
                    store, state, not_ready, notes=notes, timings=timings, started_ns=started_ns
                )
            self._phase("perceive")
            with _timed(timings, "perceive", clock.now_ns):
                view = perceive_from_views(
                    self.robot,
                    self.grasp_targets,
                    self.resetter,
                    self._guarded,
                    start=start_pose,
                    trial_index=index,
                    seed=self.config.seed,
                    config=self.config,
                    notes=notes,
                )
            frame, target = view.frame, view.target
            if target is None:
                failure = _Failure(
                    kind="no_grasp_target",
                    reason=f"no grasp target from {self.config.view_steps.views + 1} poses: {view.refusal}",
                    frame=frame,
                    start_pose=view.pose,
                )
                return self._failed(
                    store, state, failure, notes=notes, timings=timings, started_ns=started_ns
                )
            # The action runs from where I_s was seen; the reset after it goes back there.
            start_pose = view.pose
            with _timed(timings, "sample", clock.now_ns):
                action = self.policy.sample(frame.rgb, frame.depth_m, policy_rng(self.config.seed, index))
            if action.policy_version != state.policy_version:
                raise DataError(
                    f"policy sampled with version {action.policy_version}, run is at {state.policy_version}"
                )
            # From here the object may move: a crash now leaves a trial "in flight" for the resume.
            store.write_state(replace(state, in_flight_trial=index))
            with _timed(timings, "execute", clock.now_ns):
                result = self._guarded(
                    "execute", lambda: self.executor.execute(self.robot, action, target), events
                )
            if isinstance(result, ExecutionResult):
                timings.extend(result.timings)
                notes.extend(result.notes)
                if result.safety_event is not None and result.safety_event not in events:
                    self.robot.stop_all()  # the executor saw a trip the monitor did not latch
                    events.append(result.safety_event)
            if events:
                notes.append(f"ended early by a safety trip: {events[0].reason}")
            with _timed(timings, "release", clock.now_ns):
                self._guarded("release", lambda: self.executor.release(self.robot), events)
            with _timed(timings, "return_to_start", clock.now_ns):
                reset = self._return_to(start_pose, events, notes)
            with _timed(timings, "capture_final", clock.now_ns):
                final = self.robot.camera.async_read(self.config.frame_timeout_s)
            self._phase("reward")
            with _timed(timings, "reward", clock.now_ns):
                outcome = self.reward_source.get_reward(
                    RewardRequest(
                        trial_index=index,
                        object_id=self.object_id,
                        final_rgb=final.rgb,
                        safety_events=tuple(events),
                    )
                )
        except BaseException as err:
            self.robot.stop_all()  # whatever went wrong, nothing keeps moving
            self.robot.taps.trial_aborted(clock.now_ns(), repr(err))
            raise
        next_start = self._next_start(store, index)
        record = TrialRecord(
            run_id=store.manifest.run_id,
            iteration=iteration,
            rollout=rollout,
            trial_index=index,
            object_id=self.object_id,
            start_rgb=_rgb(frame.rgb),
            start_depth_m=np.ascontiguousarray(frame.depth_m, dtype=np.float32),
            final_rgb=_rgb(final.rgb),
            action=action,
            grasp_target=target,
            reward=outcome.value,
            reward_source=outcome.source,
            reward_reason=outcome.reason,
            safety_events=tuple(events),
            start_pose=start_pose,
            reset=reset,
            next_start_pose=next_start,
            started_ns=started_ns,
            ended_ns=clock.now_ns(),
            wall_time_ns=time.time_ns(),
            timings=tuple(timings),
            notes=tuple(notes),
        )
        state = self._commit(store, record, state)
        last = state.trials_done == store.manifest.total_trials
        self._between_trials(
            self._should_close(outcome.value, tripped=bool(events)), None if last else next_start
        )
        return state

    def _next_start(self, store: TrialStore, index: int) -> Pose2D:
        cfg = self.config
        return start_pose_for(index + 1, store.manifest.nominal_start_pose, cfg.seed, cfg.perturbation)

    def _commit(self, store: TrialStore, record: TrialRecord, state: RunState) -> RunState:
        """Close the trial's bag (the record names it), write the trial, then the state that counts it;
        report progress. A failed trial comes here too: its bag holds the views and resets it tried."""
        record = replace(record, bags=self.robot.taps.trial_ended(record))
        store.write_trial(record)
        state = replace(
            state,
            trials_done=record.trial_index + 1,
            next_start_pose=record.next_start_pose,
            in_flight_trial=None,
        )
        store.write_state(state)
        self._report(store, record, state)
        return state

    def _failed(
        self,
        store: TrialStore,
        state: RunState,
        failure: _Failure,
        *,
        notes: list[str],
        timings: list[PhaseTiming],
        started_ns: int,
    ) -> RunState:
        """Record a trial the loop could not run as failed (reward 0, the reason), and go on to the next
        start pose; or stop the run when it is the `max_consecutive_failed_trials`-th in a row."""
        index = state.trials_done
        iteration, rollout = divmod(index, self.config.rollouts_per_iteration)
        log.warning("trial %d failed (%s): %s", index, failure.kind, failure.reason)
        frame = failure.frame
        record = TrialRecord(
            run_id=store.manifest.run_id,
            iteration=iteration,
            rollout=rollout,
            trial_index=index,
            object_id=self.object_id,
            start_rgb=_rgb(frame.rgb),
            start_depth_m=None
            if frame.depth_m is None
            else np.ascontiguousarray(frame.depth_m, dtype=np.float32),
            final_rgb=None,
            action=None,
            grasp_target=None,
            reward=0,
            reward_source=FAILED_REWARD_SOURCE,
            reward_reason=f"trial failed ({failure.kind}): {failure.reason}",
            safety_events=(),
            start_pose=failure.start_pose,
            reset=failure.reset,
            next_start_pose=self._next_start(store, index),
            started_ns=started_ns,
            ended_ns=self.robot.clock.now_ns(),
            wall_time_ns=time.time_ns(),
            timings=tuple(timings),
            notes=tuple(notes),
            failure=TrialFailure(
                kind=failure.kind, reason=failure.reason, policy_version=state.policy_version
            ),
        )
        state = self._commit(store, record, state)
        in_a_row = _failed_in_a_row(store)
        limit = self.config.max_consecutive_failed_trials
        if in_a_row >= limit:
            self.robot.stop_all()
            raise ConsecutiveFailuresError(
                f"consecutive failed trials: run {store.manifest.run_id} stopped after {in_a_row} trials in a"
                f" row that could not run ([adapt] max_consecutive_failed_trials = {limit}); the last,"
                f" trial {index}: {failure.kind}: {failure.reason}"
            )
        last = state.trials_done == store.manifest.total_trials
        # Nothing was executed, so the object is as it was: no close, only the drive to the next start.
        self._between_trials(False, None if last else record.next_start_pose)
        return state

    def _ready_at(self, start_pose: Pose2D) -> _Failure | None:
        """Make sure a trial may start: localised, and no trip latched. None when it may; else why not,
        with a frame for the failed trial's record."""
        self._clear_latched_trip("before the trial")
        events: list[SafetyEvent] = []
        report: ResetReport | None = None
        if not self.resetter.trial_may_start():
            log.warning("trial may not start yet (localisation); returning to the start pose again")
            report = self._reset(
                start_pose, events, self._pending_notes, done=lambda _: self.resetter.trial_may_start()
            )
        self._pending_notes.extend(f"safety trip while getting ready: {e.reason}" for e in events)
        if self.resetter.trial_may_start():
            return None
        detail = "" if report is None or not report.detail else f" (last reset: {report.detail})"
        return _Failure(
            kind="not_ready",
            reason=f"the robot could not be made ready at {start_pose} in {self.config.reset_attempts} tries"
            + detail,
            frame=self.robot.camera.async_read(self.config.frame_timeout_s),
            start_pose=start_pose,
            reset=report,
        )

    def _return_to(self, goal: Pose2D, events: list[SafetyEvent], notes: list[str]) -> ResetReport | None:
        return self._reset(goal, events, notes, done=lambda got: isinstance(got, ResetReport) and got.ok)

    def _reset(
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
                self._guarded("back_off", lambda: self.executor.release(self.robot), events)
                tripped_in_a_row = 0
            before = len(events)
            got = self._guarded("return_to_start", lambda: self.resetter.return_to_start(goal), events)
            tripped_in_a_row = tripped_in_a_row + 1 if len(events) > before else 0
            if isinstance(got, ResetReport):
                report = got
            if done(got):
                return report
            log.warning(
                "return to start, attempt %d of %d, did not succeed", attempt, self.config.reset_attempts
            )
        return report

    def _between_trials(self, close: bool, next_start: Pose2D | None) -> None:
        """Close the object if asked (after a success or a trip), then drive to the next (perturbed) start
        pose, if any."""
        events: list[SafetyEvent] = []
        notes: list[str] = []
        if close:
            self._guarded("close_object", lambda: self.executor.close_object(self.robot), events)
        if next_start is not None:
            self._return_to(next_start, events, notes)
        for event in events:
            self._pending_notes.append(f"safety trip between trials: {event.reason}")
        self._pending_notes.extend(f"between trials: {note}" for note in notes)

    def _guarded(
        self, phase: str, step: Callable[[], T], events: list[SafetyEvent] | None = None
    ) -> T | None:
        """Run one phase; a safety trip stops arm and base, is recorded, and is cleared so the robot can
        be reset. Any other failure stops everything and ends the run (it can be resumed)."""
        raised: SafetyTripError | None = None
        self._phase(phase)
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

    def _phase(self, name: str) -> None:
        if self.on_phase is not None:
            self.on_phase(name, self._trials_done)

    def _clear_latched_trip(self, when: str) -> None:
        event = self.robot.safety.event
        if event is not None:
            log.warning("clearing a safety trip latched %s: %s", when, event.reason)
            self._pending_notes.append(f"safety trip latched {when}: {event.reason}")
            self.robot.stop_all()
            self.robot.safety.reset()

    # ---- one update

    def _update(self, store: TrialStore, state: RunState) -> RunState:
        iteration = state.updates_done
        self._trials_done = state.trials_done
        self._phase("update")
        indices = self._update_batch(store, iteration)
        trials = store.load_trials(indices)
        # A failed trial's 0 counts in the success rates, but it has no action to learn from.
        rewarded = [t for t in trials if t.reward is not None and not t.failed]
        from_version = self.policy.version
        began = time.monotonic()
        refused: str | None = None
        if rewarded:
            log.info("iteration %d: updating the policy on %d rewarded trials", iteration, len(rewarded))
            try:
                to_version = self.policy.update(rewarded)
            except NonFiniteUpdateError as err:
                refused = str(err)
                to_version = self._refused_update(store, iteration, from_version, err)
            else:
                if to_version <= from_version or to_version != self.policy.version:
                    raise DataError(
                        f"policy update went from version {from_version} to {to_version}: must grow"
                    )
                self.policy.save(store.checkpoint_dir)
        else:
            log.warning("iteration %d: no trial that ran has a reward; the policy is not updated", iteration)
            to_version = from_version
        store.write_update(
            UpdateRecord(
                iteration=iteration,
                from_version=from_version,
                to_version=to_version,
                trial_indices=indices,
                skipped=not rewarded,
                duration_s=time.monotonic() - began,
                wall_time_ns=time.time_ns(),
                refused=refused,
            )
        )
        state = replace(state, updates_done=iteration + 1, policy_version=to_version)
        store.write_state(state)
        return state

    def _refused_update(
        self, store: TrialStore, iteration: int, from_version: int, err: NonFiniteUpdateError
    ) -> int:
        """An update the policy refused as non-finite: stop the run, or go on at `from_version` (the
        version it returns), as `on_non_finite_update` says."""
        if self.policy.version != from_version:
            raise DataError(
                f"a refused policy update left the policy at version {self.policy.version}, "
                f"not {from_version}"
            ) from err
        if self.config.on_non_finite_update == "stop":
            self.robot.stop_all()
            raise NonFiniteUpdateStopError(
                f"non-finite update: run {store.manifest.run_id} stopped at the update after iteration "
                f"{iteration + 1} ([adapt] on_non_finite_update = 'stop'): {err}; nothing was written: "
                "change the trainer settings and resume to redo it"
            ) from err
        log.warning("iteration %d: %s; the run goes on", iteration, err)
        self._note_refused(iteration, from_version, str(err))
        return from_version

    def _note_refused(self, iteration: int, version: int, reason: str) -> None:
        """Tell the next trial's record that the update before it was refused (and why)."""
        self._pending_notes.append(
            f"the policy update after iteration {iteration + 1} was refused (non-finite) and version "
            f"{version} stays current: {reason}"
        )

    def _update_batch(self, store: TrialStore, iteration: int) -> tuple[int, ...]:
        """The trial indices the update after `iteration` learns from (`LoopConfig.update_batch`)."""
        per = self.config.rollouts_per_iteration
        first = iteration * per
        this_iteration = tuple(range(first, first + per))
        if self.config.update_batch == "iteration":
            return this_iteration
        if self.config.update_batch == "run":
            return tuple(range(first)) + this_iteration
        # "successes": read from the durable records, so a resumed run rebuilds the same batch
        earlier_successes = tuple(i for i in range(first) if (store.summary(i).reward or 0) > 0)
        return earlier_successes + this_iteration

    # ---- progress

    def _report(self, store: TrialStore, record: TrialRecord, state: RunState) -> None:
        counts = success_per_iteration(store.summaries())
        iteration_successes, iteration_rewarded = counts.get(record.iteration, (0, 0))
        progress = LoopProgress(
            trial_number=record.trial_index + 1,
            total_trials=store.manifest.total_trials,
            iteration=record.iteration,
            rollout=record.rollout,
            reward=record.reward,
            reward_source=record.reward_source,
            successes=sum(wins for wins, _ in counts.values()),
            rewarded=sum(rewarded for _, rewarded in counts.values()),
            iteration_successes=iteration_successes,
            iteration_rewarded=iteration_rewarded,
            policy_version=state.policy_version,
        )
        log.info(
            "trial %d of %d (iteration %d, rollout %d): reward %s from %s; success so far %d/%d (%.0f %%)",
            progress.trial_number,
            progress.total_trials,
            progress.iteration + 1,
            progress.rollout + 1,
            "none" if record.reward is None else f"{record.reward:+d}",
            record.reward_source,
            progress.successes,
            progress.rewarded,
            100.0 * progress.success_rate,
        )
        if self.on_progress is not None:
            self.on_progress(progress)

    def _summary(self, store: TrialStore, state: RunState, resumed: bool) -> RunSummary:
        summaries = list(store.summaries())
        counts = success_per_iteration(summaries)
        return RunSummary(
            run_id=store.manifest.run_id,
            trials=state.trials_done,
            per_iteration=tuple(counts.get(k, (0, 0)) for k in range(self.config.iterations)),
            policy_version=state.policy_version,
            deployed_version=deployed_version(summaries, state.policy_version, self.config.deploy),
            resumed=resumed,
        )


def _failed_in_a_row(store: TrialStore) -> int:
    """How many of the run's last trials in a row failed (read from the records, so it survives a resume)."""
    count = 0
    for index in reversed(store.trial_indices()):
        if store.summary(index).failure is None:
            break
        count += 1
    return count


@contextmanager
def _timed(timings: list[PhaseTiming], phase: str, now_ns: Callable[[], int]) -> Iterator[None]:
    began = now_ns()
    try:
        yield
    finally:
        timings.append(PhaseTiming(phase, (now_ns() - began) * 1e-9))


def _rgb(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return np.ascontiguousarray(image, dtype=np.uint8)
