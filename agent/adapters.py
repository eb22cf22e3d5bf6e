"""Adapters from the real subsystems to the adaptation loop's Protocols (agent/loop/protocols.py).

- `resetter_for_robot`: `agent.odometry.resetter.OdometryResetter` (the loop's `Resetter`; a failed
  reset comes back as `ok=False`) over the robot's fused wheel and visual odometry.
- `PerceptionGraspTargets`: the loop's `GraspTargetSource` over `agent.perception` (segmentation, then
  the door plane and the handle point). `agent.loop.PrivilegedGraspTargets` is the simulator-only
  fallback, marked "privileged" on every trial it serves.
- The executor needs no adapter: `agent.primitives.PrimitiveExecutor` conforms (checked by mypy below).
- `build_adaptation_loop` and `evaluate_policy` put the pieces together for the CLI and the harness;
  `attach_flight_recorder` adds the `[recorder]` (agent/recorder) to a robot before it opens.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from agent.camera.interface import RGBDFrame
from agent.episodes import Episode
from agent.errors import ConfigError, DataError, SafetyTripError
from agent.loop import AdaptationLoop, ConsecutiveFailuresError, LoopProgress, PrivilegedGraspTargets
from agent.loop.config import policy_rng, start_pose_for
from agent.loop.grasp import perceive_from_views
from agent.loop.protocols import ExecutionResult, Executor, GraspTargetSource
from agent.odometry.config import OdometryConfig
from agent.odometry.fused import FusedOdometry
from agent.odometry.fusion import OdometryFilter
from agent.odometry.reset import ReturnToStart
from agent.odometry.resetter import OdometryResetter
from agent.perception.calibration_files import CameraCalibration, load_camera_calibration
from agent.perception.grasp import perceive_grasp
from agent.perception.segmentation import Segmenter
from agent.perception.service import GraspPerceptionConfig, build_segmenter, with_calibrated_intrinsics
from agent.policy.loop_adapter import LoopPolicy
from agent.policy.trainer import PolicyTrainer
from agent.primitives.executor import PrimitiveExecutor
from agent.recorder.messages import StaticTransform
from agent.recorder.recorder import FlightRecorder
from agent.rewards.interface import RewardRequest, RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import FAILED_REWARD_SOURCE, ResetReport, SampledAction
from agent.types import GraspTarget

if TYPE_CHECKING:
    from agent.config import AgentConfig

log = logging.getLogger(__name__)

T = TypeVar("T")


def resetter_for_robot(robot: Robot, config: OdometryConfig) -> OdometryResetter:
    """The `Resetter`: the robot's wheel odometry fused with its visual odometry (when it has one),
    anchored where the robot stands now, driving `ReturnToStart` under the `[odometry]` table."""
    fused = FusedOdometry(
        OdometryFilter(config.fusion, stamp_ns=robot.clock.now_ns()),
        robot.clock,
        base=robot.base,
        vo=robot.visual_odometry,
        tap=robot.taps,
    )
    if robot.visual_odometry is None:
        log.warning("no visual odometry on this robot: resets run on wheel odometry alone")
    controller = ReturnToStart(robot.base, fused, robot.clock, config.reset)
    return OdometryResetter(controller, config.trial_gate)


class PerceptionGraspTargets:
    """`GraspTargetSource` from the loop's start frame: segment door and handle, fit the grasp geometry
    (`agent.perception`), with the calibration file's intrinsics when the config asks for them."""

    def __init__(
        self, segmenter: Segmenter, calibration: CameraCalibration, config: GraspPerceptionConfig
    ) -> None:
        self.segmenter = segmenter
        self.calibration = calibration
        self.config = config

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        """`PerceptionError` (an `AgentError`) when the frame shows no door and handle: the loop looks
        again from a step away, and records the trial as failed if no view shows one."""
        if self.config.use_calibrated_intrinsics:
            frame = with_calibrated_intrinsics(frame, self.calibration)
        masks = self.segmenter.segment(frame)
        return perceive_grasp(frame, masks, self.calibration.T_base_cam, self.config.geometry).target


if TYPE_CHECKING:  # mypy checks that the real pieces conform to the loop's Protocols

    def _targets(t: PerceptionGraspTargets) -> GraspTargetSource:
        return t

    def _executor(e: PrimitiveExecutor) -> Executor:
        return e


# ---- composition: the real pieces behind one adaptation run ---------------------------------------------


def attach_flight_recorder(robot: Robot, config: AgentConfig) -> FlightRecorder | None:
    """The unopened `FlightRecorder`, attached to the unopened `robot`, when `[recorder]` records on
    this backend; None otherwise. The camera's calibrated extrinsic goes into every bag's /tf_static."""
    if not config.recorder.enabled_for(config.robot.backend):
        return None
    transforms: tuple[StaticTransform, ...] = ()
    if config.grasp.calibration_path is not None:
        calibration = load_camera_calibration(config.grasp.calibration_path)
        transforms = (StaticTransform("base_link", "camera_color", np.asarray(calibration.T_base_cam)),)
    recorder = FlightRecorder(config.recorder, static_transforms=transforms)
    robot.attach_tap(recorder)
    return recorder


def make_grasp_targets(robot: Robot, config: AgentConfig) -> GraspTargetSource:
    """The `[grasp]` choice: perception (the `[perception]` segmenter chain with the calibration file),
    or the simulator's privileged targets (simulation only)."""
    if config.grasp.source == "privileged":
        if robot.sim is None:
            raise ConfigError("grasp.source = 'privileged' needs the simulator: use 'perception'")
        log.warning("grasp targets are PRIVILEGED (the simulator's object geometry), not perception")
        return PrivilegedGraspTargets()
    if config.grasp.calibration_path is None:
        raise ConfigError("grasp.source = 'perception' needs grasp.calibration_path (a camera calibration)")
    calibration = load_camera_calibration(config.grasp.calibration_path)
    segmenter = build_segmenter(config.perception.segmentation, calibration)
    segmenter.open()  # holds no thread; closed with the process (a model-server client is a socket)
    return PerceptionGraspTargets(segmenter, calibration, config.perception)


def open_loop_policy(
    config: AgentConfig, run_dir: Path, *, init_checkpoint: Path | None, demos: Sequence[Episode]
) -> LoopPolicy:
    """The trainer in `run_dir` (resumed when it has checkpoints, else from `init_checkpoint`), with
    `demos` as the offline BC term of every update."""
    trainer = PolicyTrainer(config.policy, config.trainer, run_dir, init_checkpoint=init_checkpoint)
    if trainer.version < 0:
        raise DataError(f"{run_dir}: no policy to adapt (give a BC checkpoint)")
    return LoopPolicy(trainer, demos)


def build_adaptation_loop(
    robot: Robot,
    *,
    config: AgentConfig,
    object_id: str,
    run_dir: Path,
    policy: LoopPolicy,
    reward_source: RewardSource,
    grasp_targets: GraspTargetSource | None = None,
    on_progress: Callable[[LoopProgress], None] | None = None,
    on_phase: Callable[[str, int], None] | None = None,
) -> AdaptationLoop:
    """The loop over an opened robot: primitives, odometry resets, grasp targets, the given reward."""
    return AdaptationLoop(
        robot=robot,
        policy=policy,
        executor=PrimitiveExecutor(config.primitives),
        resetter=resetter_for_robot(robot, config.odometry),
        grasp_targets=grasp_targets or make_grasp_targets(robot, config),
        reward_source=reward_source,
        run_dir=run_dir,
        object_id=object_id,
        config=config.adapt,
        reward_kind=config.reward.kind,
        on_progress=on_progress,
        on_phase=on_phase,
    )


# ---- evaluation without learning ---------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class EvalTrial:
    """One evaluation trial: the reward (-1 on a safety trip) and what was done. A failed trial (no
    grasp target from any view: `failure` says why) did nothing: reward 0 from the loop, no types,
    params or grasp offset, and `reset_ok` False (no return to start ran)."""

    index: int
    reward: int | None
    reward_source: str
    types: tuple[str, ...]
    params: tuple[float, ...]
    grasp_offset: tuple[float, float, float] | None
    safety: str | None
    reset_ok: bool
    policy_version: int
    failure: str | None = None


def evaluate_policy(
    robot: Robot,
    policy: LoopPolicy,
    *,
    config: AgentConfig,
    reward_source: RewardSource,
    object_id: str,
    trials: int,
    seed: int,
    greedy: bool = False,
    grasp_targets: GraspTargetSource | None = None,
    on_trial: Callable[[EvalTrial], None] | None = None,
) -> list[EvalTrial]:
    """Run `trials` trials of a fixed policy (no update): the adaptation loop's trial without learning.

    Start poses are perturbed as in the loop, seeded by `seed`; `greedy` takes the mode of every
    distribution instead of a sample. A safety trip stops arm and base, earns -1, and is cleared. A start
    without a grasp target is looked at again from fresh views as in the loop, then scored as a failed
    trial (reward 0) and the evaluation goes on; `[adapt] max_consecutive_failed_trials` of them in a row
    stop it (`ConsecutiveFailuresError`, a `RunStoppedError`).
    """
    executor = PrimitiveExecutor(config.primitives)
    resetter = resetter_for_robot(robot, config.odometry)
    targets = grasp_targets or make_grasp_targets(robot, config)
    nominal = resetter.current_pose()
    results: list[EvalTrial] = []

    def guard(phase: str, step: Callable[[], T], events: list[SafetyEvent]) -> T | None:
        return _guarded(robot, step, events)

    failed_in_a_row = 0
    for k in range(trials):
        start = start_pose_for(k, nominal, seed, config.adapt.perturbation)
        if k > 0:
            _guarded(robot, partial(resetter.return_to_start, start), [])
        events: list[SafetyEvent] = []
        view = perceive_from_views(
            robot,
            targets,
            resetter,
            guard,
            start=start,
            trial_index=k,
            seed=seed,
            config=config.adapt,
            notes=[],
        )
        frame, target = view.frame, view.target
        if target is None:
            failed_in_a_row += 1
            trial = EvalTrial(
                index=k,
                reward=0,
                reward_source=FAILED_REWARD_SOURCE,
                types=(),
                params=(),
                grasp_offset=None,
                safety=None,
                reset_ok=False,
                policy_version=policy.version,
                failure=f"no_grasp_target: {view.refusal}",
            )
            log.warning("evaluation trial %d failed: no grasp target from any view: %s", k, view.refusal)
            results.append(trial)
            if on_trial is not None:
                on_trial(trial)
            limit = config.adapt.max_consecutive_failed_trials
            if failed_in_a_row >= limit:
                raise ConsecutiveFailuresError(
                    f"consecutive failed trials: the evaluation on {object_id} stopped after"
                    f" {failed_in_a_row} trials in a row without a grasp target"
                    f" ([adapt] max_consecutive_failed_trials = {limit}); the last, trial {k}:"
                    f" {view.refusal}"
                )
            continue
        failed_in_a_row = 0
        start = view.pose  # the action runs from where I_s was seen, and the reset goes back there
        if greedy:
            s = policy.trainer.policy.act_deterministic(frame.rgb, frame.depth_m)
            action = SampledAction(
                types=s.types,
                grasp_offset=s.grasp_offset,
                params=s.params,
                log_prob_types=s.log_prob_types,
                log_prob_params=s.log_prob_continuous,
                policy_version=s.policy_version,
            )
        else:
            action = policy.sample(frame.rgb, frame.depth_m, policy_rng(seed, k))
        result = _guarded(robot, partial(executor.execute, robot, action, target), events)
        if isinstance(result, ExecutionResult) and result.safety_event is not None and not events:
            robot.stop_all()
            events.append(result.safety_event)
        _guarded(robot, partial(executor.release, robot), events)
        report = _guarded(robot, partial(resetter.return_to_start, start), events)
        final = robot.camera.async_read(config.adapt.frame_timeout_s)
        outcome = reward_source.get_reward(
            RewardRequest(
                trial_index=k, object_id=object_id, final_rgb=final.rgb, safety_events=tuple(events)
            )
        )
        trial = EvalTrial(
            index=k,
            reward=outcome.value,
            reward_source=outcome.source,
            types=tuple(t.name for t in action.types),
            params=action.params,
            grasp_offset=action.grasp_offset,
            safety=events[0].reason if events else None,
            reset_ok=isinstance(report, ResetReport) and report.ok,
            policy_version=action.policy_version,
        )
        results.append(trial)
        if on_trial is not None:
            on_trial(trial)
        if outcome.value == 1:
            _guarded(robot, partial(executor.close_object, robot), [])
    return results


def _guarded(robot: Robot, step: Callable[[], T], events: list[SafetyEvent]) -> T | None:
    """Run one phase; a safety trip stops arm and base, is recorded in `events`, and is cleared."""
    raised: SafetyTripError | None = None
    try:
        result: T | None = step()
    except SafetyTripError as err:
        result, raised = None, err
    event = robot.safety.event
    if event is None and raised is not None:
        event = SafetyEvent(robot.clock.now_ns(), str(raised))
    if event is not None:
        robot.stop_all()
        if event not in events:
            events.append(event)
        if robot.safety.tripped:
            robot.safety.reset()
    return result
