"""`AdaptationLoop`: practise on one object and improve (system.md, Algorithm), resumable after a crash.

Per trial: capture I_s; sample C, g, c; execute (ended early by a safety trip); release; return to the
start pose; capture I_f; get the reward (-1 on any trip); commit the record; then, between trials,
close the object if the reward was +1 or a trip cut the trial short, and drive to the next, perturbed,
start pose. After each iteration's rollouts: one policy update, committed as checkpoint, update
record, state.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from agent.errors import AgentError, DataError, SafetyTripError
from agent.loop.config import LoopConfig, policy_rng, start_pose_for
from agent.loop.deploy import deployed_version
from agent.loop.grasp import perceive_start
from agent.loop.protocols import ExecutionResult, Executor, GraspTargetSource, Policy, Resetter
from agent.rewards.interface import RewardRequest, RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import PhaseTiming, ResetReport, TrialRecord, success_per_iteration
from agent.trials.store import RunManifest, RunState, TrialStore, UpdateRecord
from agent.types import Pose2D

log = logging.getLogger(__name__)

T = TypeVar("T")


class LoopError(AgentError):
    """The loop cannot go on (the robot cannot be reset, the run folder does not match); resumable."""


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
        self._pending_notes: list[str] = []

    # ---- the run

    def run(self) -> RunSummary:
        store, resumed = self._open_store()
        recovery = store.recover()
        state = recovery.state
        if resumed:
            self.policy.load(store.checkpoint_dir, state.policy_version)
            if state.updates_done < self.config.iterations:
                self._prepare_resume(store, state, recovery.lost_trial)
        if self.policy.version != state.policy_version:
            raise DataError(f"policy is at version {self.policy.version}, the run at {state.policy_version}")
        per = self.config.rollouts_per_iteration
        while state.updates_done < self.config.iterations:
            if state.trials_done == (state.updates_done + 1) * per:
                state = self._update(store, state)
                continue
            state = self._trial(store, state)
        return self._summary(store, state, resumed)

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
        index = state.trials_done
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
                self._ready_at(start_pose)
            notes, self._pending_notes = list(self._pending_notes), []
            with _timed(timings, "perceive", clock.now_ns):
                frame, target = perceive_start(
                    self.robot,
                    self.grasp_targets,
                    attempts=self.config.grasp_target_attempts,
                    frame_timeout_s=self.config.frame_timeout_s,
                    notes=notes,
                )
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
                reset = self._return_to(start_pose, events)
            with _timed(timings, "capture_final", clock.now_ns):
                final = self.robot.camera.async_read(self.config.frame_timeout_s)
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
        next_start = start_pose_for(
            index + 1, store.manifest.nominal_start_pose, self.config.seed, self.config.perturbation
        )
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
        record = replace(record, bags=self.robot.taps.trial_ended(record))  # closes the trial's bag
        store.write_trial(record)
        state = replace(state, trials_done=index + 1, next_start_pose=next_start, in_flight_trial=None)
        store.write_state(state)
        self._report(store, record, state)
        last = state.trials_done == store.manifest.total_trials
        self._between_trials(
            self._should_close(outcome.value, tripped=bool(events)), None if last else next_start
        )
        return state

    def _ready_at(self, start_pose: Pose2D) -> None:
        """Make sure a trial may start: localised, and no trip latched."""
        self._clear_latched_trip("before the trial")
        events: list[SafetyEvent] = []
        for _ in range(self.config.reset_attempts):
            if self.resetter.trial_may_start():
                break
            log.warning("trial may not start yet (localisation); returning to the start pose again")
            self._guarded("ready", lambda: self.resetter.return_to_start(start_pose), events)
        self._pending_notes.extend(f"safety trip while getting ready: {e.reason}" for e in events)
        if not self.resetter.trial_may_start():
            raise LoopError(
                f"the robot could not be made ready at {start_pose} in {self.config.reset_attempts} tries"
            )

    def _return_to(self, goal: Pose2D, events: list[SafetyEvent]) -> ResetReport | None:
        report: ResetReport | None = None
        for attempt in range(self.config.reset_attempts):
            got = self._guarded("return_to_start", lambda: self.resetter.return_to_start(goal), events)
            if isinstance(got, ResetReport):
                report = got
                if got.ok:
                    return got
            log.warning(
                "return to start, attempt %d of %d, did not succeed", attempt + 1, self.config.reset_attempts
            )
        return report

    def _between_trials(self, close: bool, next_start: Pose2D | None) -> None:
        """Close the object if asked (after a success or a trip), then drive to the next (perturbed) start
        pose, if any."""
        events: list[SafetyEvent] = []
        if close:
            self._guarded("close_object", lambda: self.executor.close_object(self.robot), events)
        if next_start is not None:
            self._return_to(next_start, events)
        for event in events:
            self._pending_notes.append(f"safety trip between trials: {event.reason}")

    def _guarded(
        self, phase: str, step: Callable[[], T], events: list[SafetyEvent] | None = None
    ) -> T | None:
        """Run one phase; a safety trip stops arm and base, is recorded, and is cleared so the robot can
        be reset. Any other failure stops everything and ends the run (it can be resumed)."""
        raised: SafetyTripError | None = None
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
        indices = self._update_batch(store, iteration)
        trials = store.load_trials(indices)
        rewarded = [t for t in trials if t.reward is not None]
        from_version = self.policy.version
        began = time.monotonic()
        if rewarded:
            log.info("iteration %d: updating the policy on %d rewarded trials", iteration, len(rewarded))
            to_version = self.policy.update(rewarded)
            if to_version <= from_version or to_version != self.policy.version:
                raise DataError(f"policy update went from version {from_version} to {to_version}: must grow")
            self.policy.save(store.checkpoint_dir)
        else:
            log.warning("iteration %d: no trial has a reward; the policy is not updated", iteration)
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
            )
        )
        state = replace(state, updates_done=iteration + 1, policy_version=to_version)
        store.write_state(state)
        return state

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


@contextmanager
def _timed(timings: list[PhaseTiming], phase: str, now_ns: Callable[[], int]) -> Iterator[None]:
    began = now_ns()
    try:
        yield
    finally:
        timings.append(PhaseTiming(phase, (now_ns() - began) * 1e-9))


def _rgb(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return np.ascontiguousarray(image, dtype=np.uint8)
