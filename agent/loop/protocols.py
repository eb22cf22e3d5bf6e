"""The pieces the adaptation loop drives, as small Protocols (the real ones live in other packages).

- `Policy` (agent/policy): `version` (an int that grows with every update); `sample(rgb, depth, rng)`
  draws, from I_s (depth in m, or None), the primitive types, grasp offset and parameters with their
  log-probabilities and the version that drew them; `update(trials)` runs one update on the rewarded
  trials of one iteration (REINFORCE plus the offline BC term) and returns the new version, which
  becomes `version`, or raises `NonFiniteUpdateError` with `version` and the weights left as they were
  (the loop then goes on or stops, `LoopConfig.on_non_finite_update`); `save(folder)` writes the
  checkpoint of the current version atomically (overwriting one of the same version is allowed: an
  update interrupted by a crash is redone);
  `load(folder, version)` restores exactly that version or raises `DataError`.
- `Executor` (agent/primitives): `execute(robot, action, target)` runs the grasp and the primitives
  open loop and reports a safety trip as the result's `safety_event` or by letting `SafetyTripError`
  out; `release(robot)` opens the gripper and backs off; `face(robot, target, offset, distance)`
  squares the base to the door `distance` from the handle and stops there;
  `close_object(robot, plan, target, resetter)` is the scripted close: the hook onto the handle where
  perception sees it now (`target`), the handle driven back to where it was closed (`plan`), release;
  it returns None when it ran to its end, else why not (whether the object is closed is for the caller
  to check). None of them may leave the robot moving when they return or raise.
- `Resetter` (agent/odometry): `current_pose()` in a frame that survives a restart of the agent;
  `return_to_start(goal)` drives the base to `goal` and reports where it got and how sure it is;
  `trial_may_start()` says localisation is good enough to begin a trial.
- `GraspTargetSource` (agent/perception, or `PrivilegedGraspTargets` in simulation): the nominal grasp
  point and door normal from the start frame (`grasp_target`), or from a frame of the object standing
  open, its leaf turned further (`open_grasp_target`, for the close); `PerceptionError` when it sees none.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import ClosePlan, PhaseTiming, ResetReport, SampledAction, TrialRecord
from agent.types import NO_WIDENING, GraspTarget, Pose2D, Vec3, Widening


class SamplingPolicy(Protocol):
    """A policy a trial can run: its version and a draw from it."""

    @property
    def version(self) -> int: ...

    def sample(
        self,
        image_rgb: npt.NDArray[np.uint8],
        image_depth_m: npt.NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        widen: Widening = NO_WIDENING,
    ) -> SampledAction:
        """A draw given I_s; `widen` reaches beyond the policy's own distribution (`Widening`: the loop's
        search after an iteration without a success). A policy that replays (no distribution) ignores it."""
        ...


class Policy(SamplingPolicy, Protocol):
    """The policy the adaptation loop learns: it updates, and its versions are saved and loaded."""

    def update(self, trials: Sequence[TrialRecord]) -> int: ...

    def save(self, folder: Path) -> None: ...

    def load(self, folder: Path, version: int) -> None: ...


@dataclass(frozen=True, kw_only=True)
class ExecutionResult:
    """How an execution ended: `safety_event` when a trip cut it short; phase timings and notes.

    `hook_at_grasp` is where the hook was when it closed on the handle, in the base frame the
    execution started from (m): with the pose it started at, the scripted close's `ClosePlan`. None
    when the execution never got to close the hook. `hook_at_release`, in the same frame, is where it
    was when the last primitive ended, still on the handle; None when a trip cut the primitives short.
    `hook_path`, in the same frame, is where it was while the primitives moved the base (the leaf's
    swing), a point every cm or so it moved, and `hook_at_release` last.
    """

    safety_event: SafetyEvent | None = None
    timings: tuple[PhaseTiming, ...] = ()
    notes: tuple[str, ...] = ()
    hook_at_grasp: tuple[float, float, float] | None = None
    hook_at_release: tuple[float, float, float] | None = None
    hook_path: tuple[tuple[float, float, float], ...] = ()


class Executor(Protocol):
    def execute(self, robot: Robot, action: SampledAction, target: GraspTarget) -> ExecutionResult: ...

    def release(self, robot: Robot) -> None: ...

    def look(self, robot: Robot) -> bool: ...

    def look_aside(self, robot: Robot) -> bool | None: ...

    def face(
        self, robot: Robot, target: GraspTarget, offset: tuple[float, float, float], distance: float
    ) -> bool: ...

    def close_object(
        self, robot: Robot, plan: ClosePlan, target: GraspTarget, resetter: Resetter
    ) -> str | None: ...


class Resetter(Protocol):
    def current_pose(self) -> Pose2D: ...

    def return_to_start(self, goal: Pose2D) -> ResetReport: ...

    def trial_may_start(self) -> bool: ...


class GraspTargetSource(Protocol):
    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget: ...

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget: ...

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        """The first point from `outer` to `inner` (base frame) where `frame` shows a surface, or None
        (a slide's handle, after a pull that may have passed its end stop)."""
        ...
