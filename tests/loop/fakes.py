"""Tiny fake devices (subclasses of the agent's interfaces) and fakes of the loop's Protocols.

The fake world is one door: it opens when the first primitive is OPEN with a parameter above the
door's threshold. The fake policy learns a bias towards success from its rewards, deterministically,
and keeps a digest of every (trial, reward) it learned from, so tests can prove no trial was dropped
or learned twice.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from agent.arm.interface import Arm, ArmLimits, Frame
from agent.base.interface import BaseLimits, MobileBase, WheelOdometry
from agent.camera.interface import Camera, CameraIntrinsics, RGBDFrame
from agent.clock import ManualClock
from agent.errors import DataError, NonFiniteUpdateError
from agent.loop import AdaptationLoop, ExecutionResult, LoopConfig, LoopProgress
from agent.loop.config import NonFiniteAction, UpdateBatch
from agent.loop.deploy import DeployRule
from agent.loop.protocols import Resetter
from agent.rewards.oracle import SimOracleRewardSource
from agent.rewards.terminal import TerminalConfig, TerminalRewardSource
from agent.robot import Robot
from agent.safety import JointCurrents, SafetyMonitor
from agent.storage import atomic_write_bytes
from agent.trials import ResetReport, SampledAction, TrialRecord, TrialStore
from agent.trials.record import ClosePlan
from agent.types import (
    NO_WIDENING,
    BodyTwist,
    GraspTarget,
    Pose2D,
    Pose3D,
    PrimitiveType,
    Twist3D,
    Vec3,
    Widening,
)

THRESHOLDS_A = (5.0,) * 6


class World:
    """The door, and where the base is. With `state_file` the door keeps its state across processes,
    as a real door does across a crash of the agent."""

    def __init__(self, open_threshold: float = 0.3, state_file: Path | None = None) -> None:
        self.open_threshold = open_threshold
        self.state_file = state_file
        self._is_open = bool(state_file and state_file.exists() and json.loads(state_file.read_text()))
        self.ajar = False  # moved off shut but short of open: no success, and not closed either
        self.base_pose = Pose2D(0.0, 0.0, 0.0)

    @property
    def is_open(self) -> bool:
        return self._is_open

    @is_open.setter
    def is_open(self, value: bool) -> None:
        self._is_open = value
        if self.state_file is not None:
            atomic_write_bytes(self.state_file, json.dumps(value).encode())


class FakeBase(MobileBase):
    def __init__(self, world: World, safety: SafetyMonitor, clock: ManualClock) -> None:
        super().__init__(limits=BaseLimits(), safety=safety)
        self.world = world
        self.clock = clock
        self.sent: list[BodyTwist] = []
        self.stops = 0

    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        self.sent.append(twist)
        if twist.is_zero():
            self.stops += 1
        return twist

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        return WheelOdometry(self.clock.now_ns(), self.world.base_pose, BodyTwist())


class FakeArm(Arm):
    def __init__(self, safety: SafetyMonitor, clock: ManualClock) -> None:
        super().__init__(limits=ArmLimits(), safety=safety)
        self.clock = clock
        self.sent: list[Twist3D] = []
        self.stops = 0
        self.gripper = 1.0
        self.amps = (0.5,) * 6

    def _set_ee_twist(self, twist: Twist3D, frame: Frame, duration_s: float) -> Twist3D:
        self.sent.append(twist)
        self.clock.advance(duration_s)
        self._on_currents(JointCurrents(self.clock.now_ns(), self.amps))
        return twist

    def _stop(self) -> None:
        self.stops += 1

    def _ee_pose(self) -> Pose3D:
        return Pose3D(0.4, 0.0, 0.9)

    def _joint_currents(self, max_age_s: float | None) -> JointCurrents:
        return JointCurrents(self.clock.now_ns(), self.amps)

    def _set_gripper(self, opening: float) -> None:
        self.gripper = opening


class FakeCamera(Camera):
    """Frames that show the door: bright when open, dark when closed."""

    def __init__(self, world: World, clock: ManualClock) -> None:
        self.world = world
        self.clock = clock
        self.seq = 0
        self.intrinsics = CameraIntrinsics(width=8, height=6, fx=5.0, fy=5.0, cx=4.0, cy=3.0)

    def _frame(self) -> RGBDFrame:
        self.seq += 1
        self.clock.advance(1 / 30)
        level = 220 if self.world.is_open else 30
        rgb = np.full((6, 8, 3), level, np.uint8)
        rgb[0, 0] = (self.seq % 256, 0, 0)
        return RGBDFrame(self.clock.now_ns(), self.seq, rgb, np.ones((6, 8), np.float32), self.intrinsics)

    def read(self, timeout_s: float = 1.0) -> RGBDFrame:
        return self._frame()

    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        return self._frame()

    def read_latest(self, max_age_s: float) -> RGBDFrame:
        return self._frame()


class FakeSim:
    def __init__(self, world: World) -> None:
        self.world = world
        self.closes = 0

    def object_success(self) -> bool:
        return self.world.is_open

    def object_closed(self) -> bool:
        return not (self.world.is_open or self.world.ajar)

    def privileged_grasp_target(self) -> GraspTarget:
        return GraspTarget((0.7, 0.0, 0.95), (-1.0, 0.0, 0.0), "privileged")

    def close_object(self) -> None:
        """The simulated operator's hands (or `close_routine = "sim_reset"`)."""
        self.closes += 1
        self.world.is_open = self.world.ajar = False


def make_robot(world: World | None = None) -> Robot:
    world = world or World()
    clock = ManualClock()
    safety = SafetyMonitor(THRESHOLDS_A)
    robot = Robot(
        clock=clock,
        safety=safety,
        base=FakeBase(world, safety, clock),
        arm=FakeArm(safety, clock),
        camera=FakeCamera(world, clock),
        sim=FakeSim(world),
    )
    return robot.open()


class ScriptedPolicy:
    """Plays the given actions in order (the loop's `Policy` protocol); updates only count versions."""

    def __init__(self, actions: Sequence[SampledAction]) -> None:
        self.actions = list(actions)
        self._version = 0
        self.samples = 0

    @property
    def version(self) -> int:
        return self._version

    def sample(
        self,
        image_rgb: npt.NDArray[np.uint8],
        image_depth_m: npt.NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        widen: Widening = NO_WIDENING,
    ) -> SampledAction:
        action = self.actions[self.samples % len(self.actions)]
        self.samples += 1
        return dataclasses.replace(action, policy_version=self._version)

    def update(self, trials: Sequence[TrialRecord]) -> int:
        self._version += 1
        return self._version

    def save(self, folder: Path) -> None:
        (folder / f"scripted-v{self._version}.json").write_text(json.dumps({"version": self._version}))

    def load(self, folder: Path, version: int) -> None:
        path = folder / f"scripted-v{version}.json"
        if not path.exists():
            raise DataError(f"{path} missing")
        self._version = version


class FakePolicy:
    """pi(C, g, c | I): always (OPEN,), with c ~ N(bias, 0.4) clipped; the update moves `bias`."""

    def __init__(self, version: int = 0, bias: float = 0.0) -> None:
        self._version = version
        self.bias = bias
        self.digest = "bc"
        self.updates: list[tuple[int, ...]] = []
        self.block_update: int | None = None  # print BLOCKED and hang in this update (crash tests)
        self.block_after_save: int | None = None
        self.refuse_updates = 0  # the next this many updates raise NonFiniteUpdateError
        self.widenings: list[Widening] = []  # how far each draw was asked to reach beyond pi

    @property
    def version(self) -> int:
        return self._version

    def sample(
        self,
        image_rgb: npt.NDArray[np.uint8],
        image_depth_m: npt.NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        widen: Widening = NO_WIDENING,
    ) -> SampledAction:
        self.widenings.append(widen)
        c = float(np.clip(rng.normal(self.bias, 0.4), -1.0, 1.0))
        log_p = -0.5 * ((c - self.bias) / 0.4) ** 2 - math.log(0.4 * math.sqrt(2 * math.pi))
        return SampledAction(
            types=(PrimitiveType.OPEN,),
            grasp_offset=(0.0, 0.0, 0.0),
            params=(c,),
            log_prob_types=0.0,
            log_prob_params=min(log_p, 0.0),
            policy_version=self._version,
        )

    def update(self, trials: Sequence[TrialRecord]) -> int:
        if self.block_update == self._version:
            _block(f"update {self._version}")
        if self.refuse_updates > 0:
            self.refuse_updates -= 1
            raise NonFiniteUpdateError(f"update to version {self._version + 1}: the loss is nan")
        # REINFORCE-like: move the mean towards rewarded parameters, away from punished ones.
        step = sum((t.reward or 0) * (t.action.params[0] - self.bias) for t in trials) / len(trials)
        self.bias = float(np.clip(self.bias + 0.8 * step + 0.1, -1.0, 1.0))
        seen = ",".join(f"{t.trial_index}:{t.reward}" for t in trials)
        self.digest = hashlib.sha256(f"{self.digest}|{seen}".encode()).hexdigest()[:16]
        self.updates.append(tuple(t.trial_index for t in trials))
        self._version += 1
        return self._version

    def save(self, folder: Path) -> None:
        body = {"version": self._version, "bias": self.bias, "digest": self.digest}
        atomic_write_bytes(folder / f"policy-{self._version:04d}.json", json.dumps(body).encode())
        if self.block_after_save == self._version:
            _block(f"after save {self._version}")

    def load(self, folder: Path, version: int) -> None:
        path = folder / f"policy-{version:04d}.json"
        try:
            body = json.loads(path.read_text())
        except OSError as err:
            raise DataError(f"{path}: no checkpoint of version {version}") from err
        self._version, self.bias, self.digest = int(body["version"]), float(body["bias"]), str(body["digest"])


class FakeExecutor:
    """Opens the fake door when c > threshold; can trip the current monitor on chosen trials."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.calls = 0
        self.trip_on_calls: set[int] = set()
        self.block_on_call: int | None = None
        self.block_on_close: int | None = None
        self.releases = 0
        self.looks = 0
        self.aside: bool | None = None  # what `look_aside` answers: None, no aside pose configured
        self.look_asides = 0
        self.closes = 0
        self.failing_closes: set[int] = set()  # scripted closes (0-based) that leave the object open
        self.ajar_on_calls: set[int] = set()  # executions that leave the object ajar, short of open
        self.hook_travel_m = 0.0  # how far back from where it grasped the hook ends each execution
        self.close_plans: list[ClosePlan] = []

    def execute(self, robot: Robot, action: SampledAction, target: GraspTarget) -> ExecutionResult:
        call = self.calls
        self.calls += 1
        if self.block_on_call == call:
            _block(f"execute {call}")
        robot.arm.close_gripper()
        robot.arm.set_ee_twist(Twist3D(vx=0.05), duration_s=0.2)  # approach
        if call in self.trip_on_calls:
            robot.arm.amps = (0.5, 9.0, 0.5, 0.5, 0.5, 0.5)  # type: ignore[attr-defined]
            try:
                robot.arm.set_ee_twist(Twist3D(wz=0.3), duration_s=0.2)  # this sample trips
                robot.arm.set_ee_twist(Twist3D(wz=0.3), duration_s=0.2)  # refused: latched
            finally:
                robot.arm.amps = (0.5,) * 6  # type: ignore[attr-defined]
        robot.base.set_twist(BodyTwist(vx=0.2 * action.params[0]))
        robot.clock.sleep(1.0)
        robot.base.stop()
        if action.params[0] > self.world.open_threshold:
            self.world.is_open = True
        elif call in self.ajar_on_calls:
            self.world.ajar = True
        released = None if not self.hook_travel_m else (0.7 - self.hook_travel_m, 0.0, 0.95)
        return ExecutionResult(
            notes=(f"fake execution {call}",), hook_at_grasp=(0.7, 0.0, 0.95), hook_at_release=released
        )

    def release(self, robot: Robot) -> None:
        self.releases += 1
        robot.arm.open_gripper()

    def look(self, robot: Robot) -> bool:
        self.looks += 1
        return True

    def look_aside(self, robot: Robot) -> bool | None:
        if self.aside is not None:
            self.look_asides += 1
        return self.aside

    def face(
        self, robot: Robot, target: GraspTarget, offset: tuple[float, float, float], distance: float
    ) -> bool:
        robot.base.set_twist(BodyTwist(wz=0.1))
        robot.clock.sleep(0.5)
        robot.base.stop()
        return True

    def close_object(
        self, robot: Robot, plan: ClosePlan, target: GraspTarget, resetter: Resetter
    ) -> str | None:
        """The scripted close: drives the base back (a reset to the plan's point) and shuts the door,
        unless this close is one of `failing_closes`."""
        if self.block_on_close == self.closes:
            _block(f"close {self.closes}")
        call = self.closes
        self.closes += 1
        self.close_plans.append(plan)
        robot.base.set_twist(BodyTwist(vx=0.1))
        robot.clock.sleep(0.5)
        robot.base.stop()
        if call in self.failing_closes:
            return "the fake close slipped off the handle"
        self.world.is_open = self.world.ajar = False
        return None


class FakeResetter:
    def __init__(self, world: World) -> None:
        self.world = world
        self.goals: list[Pose2D] = []
        self.ready = True

    def current_pose(self) -> Pose2D:
        return self.world.base_pose

    def return_to_start(self, goal: Pose2D) -> ResetReport:
        self.goals.append(goal)
        reached = Pose2D(goal.x + 0.003, goal.y - 0.002, goal.yaw + 0.004)
        self.world.base_pose = reached
        return ResetReport(goal=goal, reached=reached, covariance=(1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4))

    def trial_may_start(self) -> bool:
        return self.ready


class FixedGraspTargets:
    def grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GraspTarget((0.7, 0.0, 0.95), (-1.0, 0.0, 0.0), "fake")

    def open_grasp_target(self, robot: Robot, frame: RGBDFrame) -> GraspTarget:
        return GraspTarget((0.6, -0.3, 0.95), (-0.6, -0.8, 0.0), "fake")  # the leaf turned 53 deg

    def surface_on_line(self, robot: Robot, frame: RGBDFrame, outer: Vec3, inner: Vec3) -> Vec3 | None:
        return None  # no depth to search: a slide's close goes the perception route


def _block(where: str) -> None:
    """Tell the parent test where we are, then hang until it kills us."""
    sys.stdout.write(f"BLOCKED {where}\n")
    sys.stdout.flush()
    time.sleep(3600)
    raise SystemExit(f"not killed while blocked at {where}")


class Rig:
    """One loop on fakes, with handles on every fake."""

    def __init__(
        self,
        run_dir: Path,
        *,
        iterations: int = 2,
        rollouts: int = 3,
        seed: int = 5,
        reward: str = "sim",
        world: World | None = None,
        close_after_trip: bool = True,
        deploy: DeployRule = "final",
        update_batch: UpdateBatch = "iteration",
        on_non_finite_update: NonFiniteAction = "skip",
        type_exploration_floor: float = 0.0,
        sign_flip_probability: float = 0.0,
        tripped_sign_flip_probability: float = 0.0,
        grasp_lateral_flip_probability: float = 0.0,
        tripped_type_avoid_probability: float = 0.0,
    ) -> None:
        self.world = world or World()
        self.robot = make_robot(self.world)
        assert isinstance(self.robot.sim, FakeSim)
        self.sim = self.robot.sim
        self.policy = FakePolicy()
        self.executor = FakeExecutor(self.world)
        self.resetter = FakeResetter(self.world)
        self.progress: list[LoopProgress] = []
        self.answers = io.StringIO()
        source = (
            SimOracleRewardSource(self.sim)
            if reward == "sim"
            else TerminalRewardSource(TerminalConfig(), answers=self.answers, prompts=io.StringIO())
        )
        self.loop = AdaptationLoop(
            robot=self.robot,
            policy=self.policy,
            executor=self.executor,
            resetter=self.resetter,
            grasp_targets=FixedGraspTargets(),
            reward_source=source.open(),
            run_dir=run_dir,
            object_id="door-fake",
            config=LoopConfig(
                iterations=iterations,
                rollouts_per_iteration=rollouts,
                seed=seed,
                close_after_trip=close_after_trip,
                deploy=deploy,
                update_batch=update_batch,
                on_non_finite_update=on_non_finite_update,
                type_exploration_floor=type_exploration_floor,
                sign_flip_probability=sign_flip_probability,
                tripped_sign_flip_probability=tripped_sign_flip_probability,
                grasp_lateral_flip_probability=grasp_lateral_flip_probability,
                tripped_type_avoid_probability=tripped_type_avoid_probability,
            ),
            on_progress=self.progress.append,
        )

    @property
    def store(self) -> TrialStore:
        return TrialStore.open_existing(self.loop.run_dir)
