"""The simulated robot: the agent's device interfaces over one `SimWorld`, in simulated time.

`sim_backend(request)` is the `sim` entry of the `owmm.robots` group; harness code calls
`open_sim_robot(object_id=..., seed=..., options=...)` directly for the options. Time moves
only when something calls `SimClock.sleep`, which steps the physics; the arm's joint currents reach
the safety monitor every report step, so a trip stops the base and arm inside the same sleep.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agent.arm.interface import Arm, ArmLimits, Frame
from agent.base.interface import BaseLimits, MobileBase, WheelOdometry
from agent.camera.interface import Camera, CameraIntrinsics, RGBDFrame
from agent.clock import Clock
from agent.errors import ConfigError, DeviceTimeoutError, StaleDataError
from agent.odometry.modes import realisable_twist
from agent.robot import Robot, RobotRequest
from agent.safety import JointCurrents, SafetyMonitor
from agent.types import BodyTwist, GraspTarget, Pose2D, Pose3D, Twist3D
from harness.catalogue import get_object
from harness.odometry_sim import SimulatedVisualOdometry, VisualOdometryErrorParams
from harness.render import CameraModel, render_rgbd
from harness.world import SimWorld, WorldConfig

log = logging.getLogger(__name__)

# Default per-joint current thresholds (A) of the simulated arm: above every current a correct
# expert trial draws, below what a blocked turn or a push against a latch draws. j6 (the wrist roll
# that turns levers and knobs) lies between the highest peak of a correct turn and the lowest of a turn
# against the latch, with a margin either side; the peaks are in docs/experiments.md.
DEFAULT_CURRENT_THRESHOLDS_A = (4.5, 4.5, 4.5, 4.5, 4.5, 6.0)


class WheelError(Protocol):
    """A wheel-odometry error model: turns the true body twist into what the wheels report."""

    def measure(self, true_twist: BodyTwist, dt_s: float) -> BodyTwist: ...


@dataclass(frozen=True, kw_only=True)
class SimRobotOptions:
    """Options of `open_sim_robot` beyond the object and seed."""

    start_distance: float = 0.95  # m from the handle to the base centre, along the door normal
    start_jitter: tuple[float, float, float] = (0.05, 0.05, 0.08)  # uniform +- (x m, y m, yaw rad)
    current_thresholds_a: tuple[float, ...] = DEFAULT_CURRENT_THRESHOLDS_A
    image_size: int = 128
    depth_noise: bool = True
    # A simulated T265 on the base (`harness.odometry_sim.SimulatedVisualOdometry` over the base's
    # true pose and twist, errors seeded by (seed, 0x7265)), as `Robot.visual_odometry`.
    visual_odometry: bool = True
    visual_odometry_errors: VisualOdometryErrorParams = field(default_factory=VisualOdometryErrorParams)
    world: WorldConfig = field(default_factory=WorldConfig)


class SimClock(Clock):
    """Simulated time: `sleep` advances the world by whole physics steps."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def now_ns(self) -> int:
        return self.world.now_ns()

    def sleep(self, seconds: float) -> None:
        steps = round(max(0.0, seconds) * self.world.config.physics_hz)
        for _ in range(steps):
            self.world.step()


class SimBase(MobileBase):
    """The Ranger-Mini-2-sized base: a kinematic body that follows the commanded body twist under
    acceleration limits, stopping on its own `base_watchdog_s` after the last command.

    Like the Ranger it drives one motion mode per command: only the part of a twist that the mode the
    driver would pick can drive (`realisable_twist`: crab drops the yaw rate, spin the translation).
    """

    def __init__(
        self,
        world: SimWorld,
        *,
        limits: BaseLimits,
        safety: SafetyMonitor | None,
        wheel_error: WheelError | None = None,
    ) -> None:
        super().__init__(limits=limits, safety=safety)
        self.world = world
        self.wheel_error = wheel_error
        self._odom = Pose2D(0.0, 0.0, 0.0)
        self._odom_twist = BodyTwist()
        self._odom_ns = world.now_ns()
        self._last_step = world.step_count
        world.step_hooks.append(self._integrate)

    def true_pose(self) -> Pose2D:
        """Ground truth: the base pose in the world frame (the object's frame)."""
        return self.world.base_pose

    def true_twist(self) -> BodyTwist:
        """Ground truth: the base's actual body-frame twist."""
        return self.world.base_twist

    def _integrate(self) -> None:
        dt = self.world.config.dt
        twist = self.world.base_twist
        measured = self.wheel_error.measure(twist, dt) if self.wheel_error is not None else twist
        o = self._odom
        mid = o.yaw + 0.5 * measured.wz * dt
        c, s = math.cos(mid), math.sin(mid)
        self._odom = Pose2D(
            o.x + (c * measured.vx - s * measured.vy) * dt,
            o.y + (s * measured.vx + c * measured.vy) * dt,
            o.yaw + measured.wz * dt,
        )
        self._odom_twist = measured
        self._odom_ns = self.world.now_ns()

    def _close(self) -> None:
        # The base is opened first and closed last: it owns the physics connection.
        self.world.close()

    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        realised = realisable_twist(twist)
        self.world.command_base(realised)
        return realised

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        if max_age_s is not None and (self.world.now_ns() - self._odom_ns) * 1e-9 > max_age_s:
            raise StaleDataError("wheel odometry older than allowed")
        yaw = math.atan2(math.sin(self._odom.yaw), math.cos(self._odom.yaw))
        return WheelOdometry(self._odom_ns, Pose2D(self._odom.x, self._odom.y, yaw), self._odom_twist)


class SimArm(Arm):
    """The xArm 6 with hook gripper: end-effector twist through damped-least-squares IK."""

    def __init__(self, world: SimWorld, *, limits: ArmLimits, safety: SafetyMonitor) -> None:
        super().__init__(limits=limits, safety=safety)
        self.world = world
        world.on_currents = self._report

    def _report(self, stamp_ns: int, amps: tuple[float, ...]) -> None:
        if self.is_open:
            self._on_currents(JointCurrents(stamp_ns, amps))

    def _set_ee_twist(self, twist: Twist3D, frame: Frame, duration_s: float) -> Twist3D:
        self.world.command_ee(twist, frame, duration_s)
        return twist

    def _stop(self) -> None:
        self.world.stop_arm()

    def _ee_pose(self) -> Pose3D:
        return self.world.ee_pose_arm_frame()

    def _joint_currents(self, max_age_s: float | None) -> JointCurrents:
        w = self.world
        if max_age_s is not None and (w.now_ns() - w.last_currents_ns) * 1e-9 > max_age_s:
            raise StaleDataError("joint currents older than allowed")
        return JointCurrents(w.last_currents_ns, w.last_currents)

    def _set_gripper(self, opening: float) -> None:
        self.world.set_gripper(opening)


class SimCamera(Camera):
    """The D435 on the mast: renders on demand at the current simulated time (TinyRenderer)."""

    def __init__(self, world: SimWorld, *, size: int = 128, depth_noise: bool = True, seed: int = 0) -> None:
        self.world = world
        self.model = CameraModel.d435_like(size)
        self.depth_noise = depth_noise
        self._rng = np.random.default_rng(seed)
        self._seq = 0
        self._last: RGBDFrame | None = None
        self._last_seg: npt.NDArray[np.int32] | None = None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.model.intrinsics

    def _render(self) -> RGBDFrame:
        self._require_open()
        rng = self._rng if self.depth_noise else None
        rgb, depth, seg = render_rgbd(self.world, self.model, rng)
        self._seq += 1
        self._last = RGBDFrame(self.world.now_ns(), self._seq, rgb, depth, self.model.intrinsics)
        self._last_seg = seg
        return self._last

    def read(self, timeout_s: float = 1.0) -> RGBDFrame:
        if timeout_s <= 0.0:
            raise DeviceTimeoutError("no frame within a non-positive timeout")
        return self._render()

    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        return self.read(timeout_s)

    def read_latest(self, max_age_s: float) -> RGBDFrame:
        # A 30 Hz stream always has a frame younger than 1/30 s: render one when ours is older.
        last = self._last
        if last is None or (self.world.now_ns() - last.stamp_ns) * 1e-9 > min(max_age_s, 1.0 / 30.0):
            return self._render()
        return last

    def labels_for(self, frame: RGBDFrame) -> npt.NDArray[np.int32]:
        """Ground-truth labels (`harness.render.LABELS`) of `frame`, which must be the newest frame
        this camera rendered (labels are kept for that one only); `StaleDataError` otherwise."""
        if self._last is None or self._last_seg is None:
            raise DeviceTimeoutError("no frame rendered yet")
        if frame.seq != self._last.seq or frame.stamp_ns != self._last.stamp_ns:
            raise StaleDataError(f"labels are kept for frame {self._last.seq} only, not {frame.seq}")
        return self._last_seg

    def segmentation(self) -> npt.NDArray[np.int32]:
        """Ground-truth labels of the newest frame: see `harness.render.LABELS` and `labels_for`."""
        if self._last_seg is None:
            raise DeviceTimeoutError("no frame rendered yet")
        return self._last_seg

    @property
    def body_ids(self) -> dict[str, int]:
        """pybullet body ids behind the labels: the object (frame, leaf and handle links) and the robot."""
        w = self.world
        return {"object": w.obj, "arm": w.arm, "base": w.base_body}

    @property
    def link_ids(self) -> dict[str, int]:
        """Link indices within the object body: the leaf (door or drawer front) and the handle."""
        return {"leaf": self.world.leaf_link, "handle": self.world.handle_link}


# An object this near shut reads closed: a latch bolt springs back into the strike within 0.01 rad
# (harness.world), and a drawer 1 cm out is shut to anyone looking.
CLOSED_TOLERANCE = 0.02


class SimAccess:
    """Privileged simulator hooks (`agent.robot.SimulationAccess`)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def object_success(self) -> bool:
        """Read from the leaf's joint state only: hinge angle or drawer travel past the threshold."""
        return self.world.opening() >= self.world.spec.success_threshold

    def privileged_grasp_target(self) -> GraspTarget:
        """The handle's visual centre and the door normal, in the base frame, from object geometry."""
        w = self.world
        point, _, _ = w.handle_axis_world()  # the handle's visual centre, as a mask centre gives
        normal_world = w.leaf_normal_world()
        bp = w.base_pose
        c, s = math.cos(bp.yaw), math.sin(bp.yaw)
        dx, dy = point[0] - bp.x, point[1] - bp.y
        p_base = (c * dx + s * dy, -s * dx + c * dy, float(point[2]))
        n_base = (
            c * normal_world[0] + s * normal_world[1],
            -s * normal_world[0] + c * normal_world[1],
            float(normal_world[2]),
        )
        return GraspTarget(p_base=p_base, n_base=n_base, source="privileged")

    def object_closed(self) -> bool:
        """Read from the joint state: the leaf within `CLOSED_TOLERANCE` of shut (rad, or m for a drawer)."""
        return self.world.opening() < CLOSED_TOLERANCE

    def close_object(self) -> None:
        """The harness puts the object back (the simulated operator's hands)."""
        self.world.close_object()


def open_sim_robot(
    *,
    object_id: str,
    seed: int,
    wheel_error: WheelError | None = None,
    options: SimRobotOptions | None = None,
) -> Robot:
    """Build the world for catalogue object `object_id` with the base at a seeded start pose in front
    of it, and return the (unopened) `Robot` whose devices run on it.

    Options are explicit keywords (no catch-all), so a misspelt one is a `TypeError`. The robot
    carries a simulated T265 as `visual_odometry` unless `options.visual_odometry` is False.
    """
    opts = options or SimRobotOptions()
    try:
        spec = get_object(object_id)
    except KeyError as err:  # a wrong --object: permanent, the CLI's exit 2
        raise ConfigError(str(err.args[0])) from err
    rng = np.random.default_rng([seed, 7])
    jx, jy, jyaw = opts.start_jitter
    gx, gy, _ = spec.nominal_grasp_point()
    start = Pose2D(
        gx - opts.start_distance + float(rng.uniform(-jx, jx)),
        gy + float(rng.uniform(-jy, jy)),
        float(rng.uniform(-jyaw, jyaw)),
    )
    world = SimWorld(spec, start_pose=start, config=opts.world)
    safety = SafetyMonitor(opts.current_thresholds_a)
    base = SimBase(world, limits=BaseLimits(), safety=safety, wheel_error=wheel_error)
    arm = SimArm(
        world,
        limits=ArmLimits(max_linear_speed=0.2, max_angular_speed=1.5, max_command_duration=0.5),
        safety=safety,
    )
    camera = SimCamera(world, size=opts.image_size, depth_noise=opts.depth_noise, seed=seed)
    vo = None
    if opts.visual_odometry:

        def truth() -> tuple[int, Pose2D, BodyTwist]:
            return world.now_ns(), base.true_pose(), base.true_twist()

        vo = SimulatedVisualOdometry(
            truth, opts.visual_odometry_errors, np.random.default_rng([seed, 0x7265])
        )
    return Robot(
        clock=SimClock(world),
        safety=safety,
        base=base,
        arm=arm,
        camera=camera,
        visual_odometry=vo,
        sim=SimAccess(world),
    )


def sim_backend(request: RobotRequest) -> Robot:
    """The `sim` entry of `owmm.robots`: the simulated robot in front of `request.object_id`, with the
    default options. A hardware file is not read (the service's command line names one whatever the
    config's backend), and the log says so."""
    if request.hardware_config is not None:
        log.warning(
            "robot.backend = 'sim': the hardware file %s is not used (robot.backend = 'hardware' drives it)",
            request.hardware_config,
        )
    return open_sim_robot(object_id=request.object_id, seed=request.seed)


def world_of(robot: Robot) -> SimWorld:
    """The world behind a robot made by `open_sim_robot`, for harness code (pictures, benchmarks)."""
    if not isinstance(robot.sim, SimAccess):
        raise TypeError("not a simulated robot")
    return robot.sim.world
