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
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.episodes import Episode
from agent.errors import ConfigError, DataError
from agent.loop import AdaptationLoop, ConsecutiveFailuresError, LoopProgress, PrivilegedGraspTargets
from agent.loop.config import policy_rng, start_pose_for
from agent.loop.corrections import RewardCorrections
from agent.loop.protocols import Executor, GraspTargetSource, Resetter, SamplingPolicy
from agent.loop.trial import NotRun, TrialSteps
from agent.odometry.config import OdometryConfig
from agent.odometry.ekf import OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.resetter import OdometryResetter
from agent.odometry.return_to_start import ReturnToStart
from agent.perception.calibration_files import CameraCalibration, load_camera_calibration
from agent.perception.grasp import perceive_grasp
from agent.perception.line_search import first_surface_along
from agent.perception.segmentation import Segmenter
from agent.perception.service import GraspPerceptionConfig, build_segmenter, with_calibrated_intrinsics
from agent.policy.loop_adapter import LoopPolicy
from agent.policy.trainer import PolicyTrainer
from agent.primitives.executor import PrimitiveExecutor
from agent.recorder.messages import StaticTransform
from agent.recorder.recorder import FlightRecorder
from agent.rewards.interface import RewardSource
from agent.robot import Robot
from agent.trials.record import FAILED_REWARD_SOURCE, CloseReport, ResetReport, SampledAction
from agent.types import GraspTarget, Vec3

if TYPE_CHECKING:
    from agent.config import AgentConfig

log = logging.getLogger(__name__)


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
        self,
        segmenter: Segmenter,
        calibration: CameraCalibration,
        config: GraspPerceptionConfig,
        *,
        open_segmenter: Segmenter | None = None,
    ) -> None:
        self.segmenter = segmenter
        self.open_segmenter = open_segmenter or segmenter
        self.calibration = calibration
        self.config = config

    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        """`PerceptionError` (an `AgentError`) when the frame shows no door and handle: the loop looks
        again from a step away, and records the trial as failed if no view shows one."""
        return self._target(self.segmenter, frame)

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        """The handle of an object that stands open (the close): `open_segmenter`, whose door may be
        turned further from facing the camera."""
        return self._target(self.open_segmenter, frame)

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        """The first surface on the line in the frame's depth, through the calibrated camera pose."""
        frame = self._with_intrinsics(frame)
        hit = first_surface_along(
            frame.depth_m, frame.intrinsics, self.calibration.T_base_cam, np.asarray(outer), np.asarray(inner)
        )
        return None if hit is None else (float(hit.p_base[0]), float(hit.p_base[1]), float(hit.p_base[2]))

    def _with_intrinsics(self, frame: RGBDFrame) -> RGBDFrame:
        """`frame` with the calibration file's intrinsics when the config asks for them."""
        if self.config.use_calibrated_intrinsics:
            return with_calibrated_intrinsics(frame, self.calibration)
        return frame

    def _target(self, segmenter: Segmenter, frame: RGBDFrame) -> GraspTarget:
        frame = self._with_intrinsics(frame)
        masks = segmenter.segment(frame)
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
    segmenters = [
        build_segmenter(config.perception.segmentation, calibration, open_object=open_object)
        for open_object in (False, True)
    ]
    for segmenter in segmenters:
        segmenter.open()  # holds no thread; closed with the process (a model-server client is a socket)
    return PerceptionGraspTargets(segmenters[0], calibration, config.perception, open_segmenter=segmenters[1])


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
    corrections: RewardCorrections | None = None,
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
        corrections=corrections,
    )


# ---- evaluation without learning ---------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class EvalTrial:
    """One evaluation trial: the reward (-1 on a safety trip), what was done and how the object was
    closed after it (`close`, None when it needed none). A failed trial (no grasp target from any view,
    or a robot that could not be made ready: `failure` says why) did nothing: reward 0 as in the loop,
    no types, params or grasp offset, and `reset_ok` False (no return to start ran)."""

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
    close: CloseReport | None = None


class EvaluatedPolicy(SamplingPolicy, Protocol):
    """What an evaluation asks of a policy: `LoopPolicy`, or a fixed one (agent.policy.knn)."""

    def act_greedy(
        self, image_rgb: npt.NDArray[np.uint8], image_depth_m: npt.NDArray[np.float32] | None
    ) -> SampledAction: ...


def evaluate_policy(
    robot: Robot,
    policy: EvaluatedPolicy,
    *,
    config: AgentConfig,
    reward_source: RewardSource,
    object_id: str,
    trials: int,
    seed: int,
    greedy: bool = False,
    grasp_targets: GraspTargetSource | None = None,
    executor: Executor | None = None,
    resetter: Resetter | None = None,
    on_trial: Callable[[EvalTrial], None] | None = None,
) -> list[EvalTrial]:
    """Run `trials` trials of a fixed policy (no update): the adaptation loop's trial (`TrialSteps`, the
    same readiness gate, views, resets, reward and close) without learning.

    Start poses are perturbed as in the loop, seeded by `seed`; `greedy` takes the mode of every
    distribution instead of a sample. A safety trip stops arm and base, earns -1, and is cleared. A trial
    that could not run is scored as failed (reward 0) and the evaluation goes on;
    `[adapt] max_consecutive_failed_trials` of them in a row stop it (`ConsecutiveFailuresError`).
    The grasp targets, executor and resetter default to the robot's own (`[perception]`,
    `[primitives]`, `[odometry]`).
    """
    resetter = resetter or resetter_for_robot(robot, config.odometry)
    steps = TrialSteps(
        robot=robot,
        executor=executor or PrimitiveExecutor(config.primitives),
        resetter=resetter,
        grasp_targets=grasp_targets or make_grasp_targets(robot, config),
        reward_source=reward_source,
        object_id=object_id,
        config=config.adapt,
    )
    nominal = resetter.current_pose()
    results: list[EvalTrial] = []

    def sample(k: int) -> Callable[[RGBDFrame], SampledAction]:
        def draw(frame: RGBDFrame) -> SampledAction:
            if greedy:
                return policy.act_greedy(frame.rgb, frame.depth_m)
            return policy.sample(frame.rgb, frame.depth_m, policy_rng(seed, k))

        return draw

    failed_in_a_row = 0
    for k in range(trials):
        start = start_pose_for(k, nominal, seed, config.adapt.perturbation)
        if k > 0:
            steps.drive_to_next(start)
        steps.pending_notes.clear()  # an evaluation keeps no notes
        ran = steps.ready_at(start) or steps.run(
            index=k, start_pose=start, notes=[], timings=[], sample=sample(k)
        )
        if isinstance(ran, NotRun):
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
                failure=f"{ran.kind}: {ran.reason}",
            )
            log.warning("evaluation trial %d failed (%s): %s", k, ran.kind, ran.reason)
        else:
            failed_in_a_row = 0
            trial = EvalTrial(
                index=k,
                reward=ran.outcome.value,
                reward_source=ran.outcome.source,
                types=tuple(t.name for t in ran.action.types),
                params=ran.action.params,
                grasp_offset=ran.action.grasp_offset,
                safety=ran.events[0].reason if ran.events else None,
                reset_ok=isinstance(ran.reset, ResetReport) and ran.reset.ok,
                policy_version=ran.action.policy_version,
                close=ran.close,
            )
        results.append(trial)
        if on_trial is not None:
            on_trial(trial)
        limit = config.adapt.max_consecutive_failed_trials
        if isinstance(ran, NotRun) and failed_in_a_row >= limit:
            robot.stop_all()
            raise ConsecutiveFailuresError(
                f"consecutive failed trials: the evaluation on {object_id} stopped after"
                f" {failed_in_a_row} trials in a row that could not run"
                f" ([adapt] max_consecutive_failed_trials = {limit}); the last, trial {k}:"
                f" {ran.kind}: {ran.reason}"
            )
    return results
