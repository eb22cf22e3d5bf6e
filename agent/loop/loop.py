"""`AdaptationLoop`: practise on one object and improve (system.md, Algorithm), resumable after a crash.

Per trial (`agent.loop.trial.TrialSteps`, the same steps as the evaluation's): capture I_s; sample
C, g, c; execute (ended early by a safety trip); release; return to the start pose; capture I_f; get
the reward (-1 on any trip); close the object if the reward was +1 or a trip cut the trial short (the
scripted close, then the operator while it reads open); commit the record; drive to the next,
perturbed, start pose. After each iteration's rollouts: one policy update, committed as checkpoint, update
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
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.errors import (
    AgentError,
    DataError,
    DeviceError,
    NonFiniteUpdateError,
    OperatorNeededError,
)
from agent.loop.config import LoopConfig, policy_rng, start_pose_for
from agent.loop.corrections import RewardCorrections
from agent.loop.deploy import deployed_version
from agent.loop.protocols import Executor, GraspTargetSource, Policy, Resetter
from agent.loop.trial import NotRun, TrialSteps, timed
from agent.rewards.interface import RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import (
    FAILED_REWARD_SOURCE,
    PhaseTiming,
    SampledAction,
    TrialFailure,
    TrialRecord,
    success_per_iteration,
)
from agent.trials.store import RunManifest, RunState, TrialStore, UpdateRecord
from agent.types import NO_WIDENING, Pose2D, PrimitiveType, Widening

log = logging.getLogger(__name__)


class LoopError(AgentError):
    """The loop cannot go on (a run that stopped: `RunStoppedError`); resumable."""


# What stopped a run before its last trial (`RunStoppedError.cause`).
StopCause = Literal["device_fault", "operator_stop", "consecutive_failures", "non_finite_update", "low_disk"]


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


class LowDiskSpaceError(RunStoppedError, OperatorNeededError):
    """The run folder's disk has less room than `[adapt] min_free_disk_mib`: the run stops before the
    next trial or update writes anything; it resumes once room is made (exit 2: no restart into it)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, cause="low_disk")


def require_free_disk(path: Path, min_free_mib: float) -> None:
    """Raise `LowDiskSpaceError` if the disk holding `path` has less than `min_free_mib` MiB free."""
    if min_free_mib <= 0.0:
        return
    free_mib = shutil.disk_usage(path).free / 2**20
    if free_mib < min_free_mib:
        raise LowDiskSpaceError(
            f"low disk: {free_mib:.0f} MiB free on the disk of {path}, under [adapt] min_free_disk_mib ="
            f" {min_free_mib:g}: make room, then resume"
        )


class DeviceFaultStopError(RunStoppedError, DeviceError):
    """A device fault stopped the run; the device's own error is `__cause__`."""

    def __init__(self, message: str) -> None:
        super().__init__(message, cause="device_fault")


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
        corrections: RewardCorrections | None = None,
    ) -> None:
        self.robot = robot
        self.policy = policy
        self.run_dir = run_dir
        self.object_id = object_id
        self.reward_kind = reward_kind or reward_source.name
        # The executor, resetter, grasp targets and reward source live in `steps`: one trial's phases,
        # shared with the evaluation.
        self.on_progress = on_progress
        # Called as each phase begins, with the number of trials committed: the loop's own progress
        # (the service's STATUS= and WATCHDOG=1), so a phase that hangs stops the calls.
        self.on_phase = on_phase
        # The operator's reward corrections (the console's), applied only on this thread
        # (agent.loop.corrections): after each commit, as each phase begins, before an update's batch.
        self.corrections = corrections
        self._store: TrialStore | None = None
        self.steps = TrialSteps(
            robot=robot,
            executor=executor,
            resetter=resetter,
            grasp_targets=grasp_targets,
            reward_source=reward_source,
            object_id=object_id,
            config=config,
            on_phase=self._phase,
        )

    def _phase(self, name: str, trials_done: int) -> None:
        if self.corrections is not None and self._store is not None:
            self.corrections.drain(self._store)
        if self.on_phase is not None:
            self.on_phase(name, trials_done)

    @property
    def config(self) -> LoopConfig:
        return self.steps.config

    @config.setter
    def config(self, config: LoopConfig) -> None:
        self.steps.config = config

    @property
    def executor(self) -> Executor:
        return self.steps.executor

    @property
    def resetter(self) -> Resetter:
        return self.steps.resetter

    # ---- the run

    def run(self) -> RunSummary:
        """Run or resume the run to its end. Raises `RunStoppedError` (its `cause` and message say
        which) for a device fault (`DeviceFaultStopError`) or too many failed trials in a row; an operator
        stop (`KeyboardInterrupt`, `SystemExit`) goes on unwrapped with a note; a `DataError` (run
        folder, policy) as itself. Every one leaves the robot stopped and the run resumable."""
        store, resumed = self._open_store()
        self._store = store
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
        finally:
            if self.corrections is not None:
                self.corrections.end()

    def _run(self, store: TrialStore, resumed: bool) -> RunSummary:
        require_free_disk(self.run_dir, self.config.min_free_disk_mib)  # a resume may close the object first
        recovery = store.recover()
        state = recovery.state
        self.steps.trials_done = state.trials_done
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
                self._prepare_resume(state, recovery.lost_trial)
        if self.policy.version != state.policy_version:
            raise DataError(f"policy is at version {self.policy.version}, the run at {state.policy_version}")
        while state.updates_done < self.config.iterations:
            require_free_disk(self.run_dir, self.config.min_free_disk_mib)  # before anything is written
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

    def _prepare_resume(self, state: RunState, lost_trial: int | None) -> None:
        """Put the robot and the object back where the next trial expects them. A committed trial closed
        its object before its record was written; a trial lost in flight may have left it open."""
        self.robot.stop_all()
        self.steps.clear_latched_trip("resume")
        if lost_trial is not None:
            log.warning(
                "trial %d was in flight when the run stopped: it is not counted and runs again", lost_trial
            )
            notes = [f"trial {lost_trial} was lost in flight before this one; the robot was reset"]
            events: list[SafetyEvent] = []
            self.steps.guarded("release", lambda: self.executor.release(self.robot), events)
            notes.extend(f"safety trip while resuming: {e.reason}" for e in events)
            self.steps.pending_notes.extend(notes)
        self.steps.drive_to_next(state.next_start_pose)
        # A lost trial's close plan was lost with it: whether the object is open is asked, and the
        # operator closes it if it is.
        if (
            lost_trial is not None
            and self.config.close_after_lost_trial
            and not self.steps.object_closed(lost_trial)
        ):
            frame = self.robot.camera.async_read(self.config.frame_timeout_s)
            report = self.steps.close(lost_trial, None, frame, self.steps.pending_notes)
            self.steps.pending_notes.append(
                f"the object was open after the lost trial {lost_trial}: closed by the {report.method}"
            )

    # ---- one trial

    def _trial(self, store: TrialStore, state: RunState) -> RunState:
        per = self.config.rollouts_per_iteration
        index = self.steps.trials_done = state.trials_done
        iteration, rollout = divmod(index, per)
        start_pose = state.next_start_pose
        clock = self.robot.clock
        started_ns = clock.now_ns()
        timings: list[PhaseTiming] = []
        self.robot.taps.trial_started(
            run_dir=self.run_dir, run_id=store.manifest.run_id, trial_index=index, stamp_ns=started_ns
        )

        widen = self._widening(store, iteration)

        def sample(frame: RGBDFrame) -> SampledAction:
            rng = policy_rng(self.config.seed, index)
            action = self.policy.sample(frame.rgb, frame.depth_m, rng, widen=widen)
            if widen.widens:
                tripped = ", ".join(f"step {k} {kind.name} {sign:+.0f}" for k, kind, sign in widen.tripped)
                flips = (
                    f"; tripped directions ({tripped}) with {widen.tripped_flip:g}"
                    if widen.flips_tripped
                    else ""
                )
                if widen.avoids_tripped_types:
                    flips += f"; tripped types ({tripped}) drawn again with {widen.tripped_type_avoid:g}"
                if widen.grasp_lateral_flip > 0.0:
                    flips += f"; the grasp's side flipped with {widen.grasp_lateral_flip:g}"
                notes.append(
                    f"drawn widened (types with the exploration floor {widen.type_floor:g}, signs flipped "
                    f"with probability {widen.sign_flip:g}{flips}): no trial of the iteration before"
                    " succeeded"
                )
            if action.policy_version != state.policy_version:
                raise DataError(
                    f"policy sampled with version {action.policy_version}, run is at {state.policy_version}"
                )
            return action

        def in_flight(_: SampledAction) -> None:
            # From here the object may move: a crash now leaves a trial "in flight" for the resume.
            store.write_state(replace(state, in_flight_trial=index))

        try:
            with timed(timings, "ready", clock.now_ns):
                not_ready = self.steps.ready_at(start_pose)
            notes, self.steps.pending_notes = list(self.steps.pending_notes), []
            if not_ready is not None:
                return self._failed(
                    store, state, not_ready, notes=notes, timings=timings, started_ns=started_ns
                )
            ran = self.steps.run(
                index=index,
                start_pose=start_pose,
                notes=notes,
                timings=timings,
                sample=sample,
                before_motion=in_flight,
            )
        except BaseException as err:
            self.robot.stop_all()  # whatever went wrong, nothing keeps moving
            self.robot.taps.trial_aborted(clock.now_ns(), repr(err))
            raise
        if isinstance(ran, NotRun):
            return self._failed(store, state, ran, notes=notes, timings=timings, started_ns=started_ns)
        next_start = self._next_start(store, index)
        frame, final, outcome = ran.frame, ran.final, ran.outcome
        record = TrialRecord(
            run_id=store.manifest.run_id,
            iteration=iteration,
            rollout=rollout,
            trial_index=index,
            object_id=self.object_id,
            start_rgb=_rgb(frame.rgb),
            start_depth_m=np.ascontiguousarray(frame.depth_m, dtype=np.float32),
            final_rgb=_rgb(final.rgb),
            action=ran.action,
            grasp_target=ran.target,
            reward=outcome.value,
            reward_source=outcome.source,
            reward_reason=outcome.reason,
            safety_events=ran.events,
            start_pose=ran.start_pose,
            reset=ran.reset,
            next_start_pose=next_start,
            started_ns=started_ns,
            ended_ns=clock.now_ns(),
            wall_time_ns=time.time_ns(),
            timings=tuple(timings),
            notes=tuple(notes),
            close=ran.close,
            close_plan=ran.close_plan,
        )
        state = self._commit(store, record, state)
        last = state.trials_done == store.manifest.total_trials
        self.steps.drive_to_next(None if last else next_start)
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
        self.steps.trials_done = state.trials_done  # the phases after the commit (the drive on) count it
        if self.corrections is not None:
            self.corrections.drain(store)  # requests for the trial before, accepted while it was the last
            self.corrections.offer(record.trial_index, record.reward, refusal=_not_correctable(record))
        self._report(store, record, state)
        return state

    def _failed(
        self,
        store: TrialStore,
        state: RunState,
        failure: NotRun,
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
        self.steps.drive_to_next(None if last else record.next_start_pose)
        return state

    # ---- one update

    def _update(self, store: TrialStore, state: RunState) -> RunState:
        iteration = state.updates_done
        self.steps.trials_done = state.trials_done
        self.steps.phase("update")
        if self.corrections is not None:
            self.corrections.seal(store)  # from here the update uses the trials: no more corrections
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
        self.steps.pending_notes.append(
            f"the policy update after iteration {iteration + 1} was refused (non-finite) and version "
            f"{version} stays current: {reason}"
        )

    def _widening(self, store: TrialStore, iteration: int) -> Widening:
        """The configured widening (`type_exploration_floor`, `sign_flip_probability`,
        `grasp_lateral_flip_probability`, and what tripped, with `tripped_sign_flip_probability` and
        `tripped_type_avoid_probability`) if no trial of the iteration before
        `iteration` earned R > 0, else none (read from the durable records, so a resumed run draws as
        the first try would have)."""
        cfg = self.config
        configured = Widening(
            cfg.type_exploration_floor,
            cfg.sign_flip_probability,
            grasp_lateral_flip=cfg.grasp_lateral_flip_probability,
        )
        uses_trips = cfg.tripped_sign_flip_probability > 0.0 or cfg.tripped_type_avoid_probability > 0.0
        if not (configured.widens or uses_trips) or iteration == 0:
            return NO_WIDENING
        per = cfg.rollouts_per_iteration
        previous = range((iteration - 1) * per, iteration * per)
        summaries = [store.summary(i) for i in previous]
        if any((s.reward or 0) > 0 for s in summaries):
            return NO_WIDENING
        if uses_trips:
            tripped: list[tuple[int, PrimitiveType, float]] = []
            for s in summaries:
                if s.safety_trips:
                    record = store.load_trial(s.trial_index)
                    step = record.tripped_step  # 0: the grasp, i: the i-th primitive
                    if step is None or step == 0 or record.action is None:
                        continue
                    k = step - 1
                    cut = (k, record.action.types[k], math.copysign(1.0, record.action.params[k]))
                    if cut not in tripped:
                        tripped.append(cut)
            configured = configured._replace(
                tripped=tuple(tripped),
                tripped_flip=cfg.tripped_sign_flip_probability,
                tripped_type_avoid=cfg.tripped_type_avoid_probability,
            )
        return configured if configured.widens else NO_WIDENING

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


def _not_correctable(record: TrialRecord) -> str:
    """Why the operator may not correct `record`'s reward ("" when they may): the rules the record keeps."""
    if record.failed:
        return "it could not run; its 0 is the loop's, not a judgement"
    if record.safety_events:
        return "it had a safety trip; its -1 is the safety rule's"
    return ""


def _failed_in_a_row(store: TrialStore) -> int:
    """How many of the run's last trials in a row failed (read from the records, so it survives a resume)."""
    count = 0
    for index in reversed(store.trial_indices()):
        if store.summary(index).failure is None:
            break
        count += 1
    return count


def _rgb(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return np.ascontiguousarray(image, dtype=np.uint8)
