"""The pybullet world: one articulated object, the xArm 6 on a Ranger-Mini-2-sized base, and physics.

Everything advances only through `step()` (240 Hz by default), which the simulated clock calls from
`sleep`. World frame = the object's frame (x into the object, y left, z up); the robot starts in
front of it facing +x. Robot and object do not collide: they interact only through the hook grasp,
a pair of force-bounded point constraints, so a grasp pulled too hard or in the wrong place slips.
"""

from __future__ import annotations

import logging
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet as p
import pybullet_data

from agent.types import BodyTwist, Pose2D, Pose3D, Twist3D, wrap_angle
from harness.objects import HANDLE_LINK, LEAF_LINK, ObjectSpec, to_urdf

log = logging.getLogger(__name__)

Vec3 = npt.NDArray[np.float64]

ARM_JOINTS = (1, 2, 3, 4, 5, 6)
GRIPPER_JOINTS = (8, 9, 10, 11, 12, 13)
TOOL_LINK = 7  # xarm_gripper_base_link, on the flange
ARM_MAX_TORQUE = (50.0, 50.0, 32.0, 32.0, 32.0, 20.0)  # N m, from the URDF
BASE_SIZE = (0.74, 0.50, 0.35)  # Ranger Mini 2 footprint and body height, m
LOCK_FORCE = 1.0e4  # N m (N): what holds a real object's other doors and drawers shut


@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    """Physics and robot geometry of the simulated world (SI units)."""

    physics_hz: float = 120.0
    solver_iterations: int = 30
    arm_control_every: int = 1  # physics steps per arm IK update
    current_report_every: int = 1  # physics steps per joint-current sample (120 Hz)
    arm_mount: tuple[float, float, float] = (0.20, 0.0, 0.55)  # arm base in the mobile base frame
    tcp_offset: float = 0.172  # m along the flange z-axis to the hook
    camera_mount: tuple[float, float, float] = (0.05, 0.0, 1.35)  # D435 in the base frame
    camera_pitch: float = 0.30  # rad, looking down
    dls_damping: float = 0.04
    joint_kp: tuple[float, ...] = (300.0, 300.0, 200.0, 30.0, 20.0, 5.0)  # N m/rad
    joint_kd: tuple[float, ...] = (20.0, 20.0, 10.0, 0.0, 0.0, 0.0)  # N m s/rad
    wrist_gain: float = 20.0  # 1/s: wrist joint velocity per rad of lag
    max_joint_lag: float = 0.15  # rad the target may run ahead of a blocked joint
    # Bound on the explicit servo's step index (`servo_gain_scale`); 2 is where it chatters, the
    # catalogue's expert trials stay below 1.2.
    servo_step_index_max: float = 1.5
    grasp_force: float = 80.0  # N: bound of each of the hook's two anchor points
    grasp_spacing: float = 0.05  # m: the anchors sit this far above and below the hook centre
    # m: hook centre to handle axis for a grasp to form. The xArm gripper opens 86 mm, so closing it
    # encloses a bar up to about 4 cm either side of the jaw centre (v3 used 3 cm: a quarter of BC's
    # sampled grasps, 0.3 std x 8 cm offset scale, then missed even a plain handle).
    grasp_capture_radius: float = 0.04
    slip_distance: float = 0.02  # m: anchor separation at which the grasp is lost
    hook_follow: float = 0.8  # fraction of the hook-to-handle offset taken up per arm control step
    joint_max_accel: float = 6.0  # rad/s² on the commanded joint velocities
    hooked_wrist_torque: float = 2.0  # N m: the wrist roll's limit while the hooked base moves
    hooked_shoulder_torque: float = 8.0  # N m: the shoulder's torque limit while hooked
    # Joint "current" = torque / torque constant (N m / A); chosen so the rated torque is ~5 A.
    torque_constants: tuple[float, ...] = (10.0, 10.0, 6.4, 6.4, 6.4, 0.4)
    base_watchdog_s: float = 0.3  # the base stops when its command is not refreshed this long
    base_max_linear_accel: float = 1.0
    base_max_angular_accel: float = 2.0

    def __post_init__(self) -> None:
        if self.physics_hz <= 0 or self.arm_control_every < 1 or self.current_report_every < 1:
            raise ValueError("physics_hz, arm_control_every, current_report_every must be positive")
        if len(self.torque_constants) != 6 or any(k <= 0 for k in self.torque_constants):
            raise ValueError("torque_constants: expected 6 positive numbers")

    @property
    def dt(self) -> float:
        return 1.0 / self.physics_hz


def _quat_to_matrix(q: tuple[float, ...] | list[float]) -> npt.NDArray[np.float64]:
    return np.array(p.getMatrixFromQuaternion(q), dtype=float).reshape(3, 3)


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


class SimWorld:
    """One simulated trial scene; not thread-safe, owned by the simulated clock's caller."""

    def __init__(self, spec: ObjectSpec, *, start_pose: Pose2D, config: WorldConfig | None = None) -> None:
        self.spec = spec
        self.config = config or WorldConfig()
        self.cid = p.connect(p.DIRECT)
        self.step_count = 0
        self.on_currents: Callable[[int, tuple[float, ...]], None] | None = None
        self.step_hooks: list[Callable[[], None]] = []  # called after every physics step
        c = self.cid
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(self.config.dt, physicsClientId=c)
        p.setPhysicsEngineParameter(
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=c)
        mesh = spec.mesh
        # Link indices of the leaf and the handle, and the leaf's closed joint position.
        self.leaf_link = LEAF_LINK if mesh is None else mesh.leaf_link
        self.handle_link = HANDLE_LINK if mesh is None else mesh.handle_link
        self._leaf_zero = 0.0 if mesh is None else mesh.leaf_zero
        self._handle_zero = 0.0 if mesh is None else mesh.handle_zero
        with tempfile.TemporaryDirectory(prefix="owmm-obj-") as tmp:
            path = Path(tmp) / "object.urdf"
            path.write_text(to_urdf(spec) if mesh is None else mesh.urdf)
            if mesh is None:
                self.obj = p.loadURDF(str(path), useFixedBase=True, physicsClientId=c)
            else:
                self.obj = p.loadURDF(
                    str(path),
                    list(mesh.base_position),
                    list(mesh.base_orientation),
                    useFixedBase=True,
                    physicsClientId=c,
                )
        self._setup_object_joints()
        # Nothing touches anything: the robot meets the object only through the hook's constraints.
        for link in range(-1, p.getNumJoints(self.obj, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.obj, link, 0, 0, physicsClientId=c)

        self.base_pose = start_pose
        self.base_twist = BodyTwist()  # actual, after acceleration limits
        self._base_cmd = BodyTwist()
        self._base_cmd_until = 0
        bx, by, bz = BASE_SIZE
        vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[bx / 2, by / 2, bz / 2],
            rgbaColor=[0.15, 0.15, 0.15, 1],
            physicsClientId=c,
        )
        mast = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[0.03, 0.03, 0.5],
            rgbaColor=[0.6, 0.6, 0.6, 1],
            visualFramePosition=[-0.05, 0.0, 0.65],
            physicsClientId=c,
        )
        self.base_body = p.createMultiBody(
            0.0,
            -1,
            vis,
            [start_pose.x, start_pose.y, bz / 2],
            linkMasses=[0.0],
            linkCollisionShapeIndices=[-1],
            linkVisualShapeIndices=[mast],
            linkPositions=[[0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_FIXED],
            linkJointAxis=[[0, 0, 1]],
            physicsClientId=c,
        )
        self.arm = p.loadURDF("xarm/xarm6_with_gripper.urdf", useFixedBase=True, physicsClientId=c)
        for link in range(-1, p.getNumJoints(self.arm, physicsClientId=c)):
            p.setCollisionFilterGroupMask(self.arm, link, 0, 0, physicsClientId=c)
        # The arm joints run on torque control (our servo); switch off pybullet's default motors.
        p.setJointMotorControlArray(
            self.arm, list(ARM_JOINTS), p.VELOCITY_CONTROL, forces=[0.0] * 6, physicsClientId=c
        )
        p.setCollisionFilterGroupMask(self.base_body, -1, 0, 0, physicsClientId=c)
        self.grasp: list[int] = []
        self._joint_velocity = np.zeros(6)
        self._gravity = np.zeros(6)
        self._servo_scale = 1.0
        self._servo_scale_q: npt.NDArray[np.float64] | None = None
        self._tau = np.zeros(6)
        info = [p.getJointInfo(self.arm, j, physicsClientId=c) for j in ARM_JOINTS]
        self._q_lower = np.array([i[8] for i in info])
        self._q_upper = np.array([i[9] for i in info])
        self._place_robot()
        self._home_q = self._solve_home()
        self.q_target = np.array(self._home_q)
        self.reset_arm()
        self._ee_twist = np.zeros(6)
        self._ee_frame = "base"
        self._ee_until = 0
        self.gripper_opening = 1.0
        self._grasp_child: list[tuple[float, float, float]] = []
        self._grasp_parent: list[tuple[float, float, float]] = []
        self.grasp_lost = False
        self.latched = spec.category in ("A", "B")
        self.max_opening = 0.0
        self.last_currents: tuple[float, ...] = (0.0,) * 6
        self.last_currents_ns = 0

    # ---- object ---------------------------------------------------------------------------------

    def _setup_object_joints(self) -> None:
        c, s = self.cid, self.spec
        leaf = self.leaf_link
        p.changeDynamics(self.obj, leaf, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        for link in (leaf, self.handle_link):
            p.setJointMotorControl2(
                self.obj, link, p.VELOCITY_CONTROL, targetVelocity=0.0, force=0.0, physicsClientId=c
            )
        if s.mesh is not None:
            p.resetJointState(self.obj, leaf, self._leaf_zero, 0.0, physicsClientId=c)
            if self.handle_link != leaf:
                p.resetJointState(self.obj, self.handle_link, self._handle_zero, 0.0, physicsClientId=c)
            # The other doors and drawers of a real object stay shut: a position motor far stronger
            # than anything in the scene (nothing but gravity acts on them; the hook holds only the leaf).
            for joint, closed in s.mesh.locked:
                p.resetJointState(self.obj, joint, closed, 0.0, physicsClientId=c)
                p.setJointMotorControl2(
                    self.obj,
                    joint,
                    p.POSITION_CONTROL,
                    targetPosition=closed,
                    positionGain=1.0,
                    force=LOCK_FORCE,
                    physicsClientId=c,
                )
        self._leaf_friction = s.hinge_friction
        self._leaf_rest_rot = _quat_to_matrix(self._link_frame(self.obj, leaf)[1])

    def opening(self) -> float:
        """Hinge angle (rad) or drawer travel (m) of the leaf: the success signal's only input."""
        q = float(p.getJointState(self.obj, self.leaf_link, physicsClientId=self.cid)[0])
        return q - self._leaf_zero

    def handle_angle(self) -> float:
        if self.spec.category not in ("A", "B"):
            return 0.0
        q = float(p.getJointState(self.obj, self.handle_link, physicsClientId=self.cid)[0])
        return q - self._handle_zero

    def _object_forces(self) -> None:
        """Latch, closer, friction and handle spring: joint motors with bounded torque."""
        c, s = self.cid, self.spec
        q = self.opening()
        if s.category in ("A", "B"):
            h = self.handle_angle()
            if self.latched and h >= s.unlatch_angle:
                self.latched = False
                log.debug("latch released at handle angle %.3f", h)
            elif not self.latched and h < s.unlatch_angle and q < 0.01:
                self.latched = True  # the bolt springs back into the strike
            # Return spring: a bounded torque towards rest.
            p.setJointMotorControl2(
                self.obj,
                self.handle_link,
                p.POSITION_CONTROL,
                targetPosition=self._handle_zero,
                positionGain=0.05,
                force=s.handle_spring,
                physicsClientId=c,
            )
        if self.latched:
            p.setJointMotorControl2(
                self.obj,
                self.leaf_link,
                p.POSITION_CONTROL,
                targetPosition=self._leaf_zero,
                force=s.latch_strength,
                physicsClientId=c,
            )
        elif q < s.closer_zone and s.closer_torque > 0.0:
            p.setJointMotorControl2(
                self.obj,
                self.leaf_link,
                p.POSITION_CONTROL,
                targetPosition=self._leaf_zero,
                positionGain=0.02,
                force=s.closer_torque + s.hinge_friction,
                physicsClientId=c,
            )
        else:
            p.setJointMotorControl2(
                self.obj,
                self.leaf_link,
                p.VELOCITY_CONTROL,
                targetVelocity=0.0,
                force=s.hinge_friction,
                physicsClientId=c,
            )

    def close_object(self) -> None:
        """Put the leaf and handle back at rest and latch (the scripted close routine's end state)."""
        self.release_grasp()
        p.resetJointState(self.obj, self.leaf_link, self._leaf_zero, 0.0, physicsClientId=self.cid)
        if self.spec.category in ("A", "B"):
            p.resetJointState(self.obj, self.handle_link, self._handle_zero, 0.0, physicsClientId=self.cid)
        self.latched = self.spec.category in ("A", "B")
        self.max_opening = 0.0

    def leaf_normal_world(self) -> Vec3:
        """Unit normal of the leaf's outer face (towards the robot when closed), world frame."""
        _, orn = self._link_frame(self.obj, self.leaf_link)
        normal = _quat_to_matrix(orn) @ np.array([-1.0, 0.0, 0.0])
        if self.spec.mesh is not None:
            # A real leaf's link frame is the dataset's, not ours: the closed face's normal is -x of
            # the object frame, turned by how far the leaf has turned since.
            normal = _quat_to_matrix(orn) @ (self._leaf_rest_rot.T @ np.array([-1.0, 0.0, 0.0]))
        return normal

    def close(self) -> None:
        """Disconnect the physics client; idempotent."""
        if self.cid >= 0:
            p.disconnect(physicsClientId=self.cid)
            self.cid = -1

    def object_point_world(self, link: int, local: tuple[float, float, float]) -> Vec3:
        """A point given in a link's frame of the object, in world coordinates."""
        pos, orn = self._link_frame(self.obj, link)
        return np.asarray(pos) + _quat_to_matrix(orn) @ np.asarray(local)

    def _com_frame(self, body: int, link: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """A link's centre-of-mass frame, the frame constraint pivots are given in."""
        st = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.cid)
        return st[0], st[1]

    def _link_frame(self, body: int, link: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        if link == -1:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            return pos, orn
        st = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.cid)
        return st[4], st[5]

    # ---- robot placement ---------------------------------------------------------------------

    def arm_base_world(self) -> tuple[Vec3, npt.NDArray[np.float64]]:
        """Position and rotation matrix of the arm base frame in the world."""
        mx, my, mz = self.config.arm_mount
        bp = self.base_pose
        cy, sy = math.cos(bp.yaw), math.sin(bp.yaw)
        pos = np.array([bp.x + cy * mx - sy * my, bp.y + sy * mx + cy * my, mz])
        rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        return pos, rot

    def _place_robot(self) -> None:
        bp = self.base_pose
        p.resetBasePositionAndOrientation(
            self.base_body, [bp.x, bp.y, BASE_SIZE[2] / 2], _yaw_quat(bp.yaw), physicsClientId=self.cid
        )
        pos, _ = self.arm_base_world()
        p.resetBasePositionAndOrientation(self.arm, pos.tolist(), _yaw_quat(bp.yaw), physicsClientId=self.cid)

    def _solve_home(self) -> list[float]:
        """A ready pose: hook 0.3 m ahead of and 0.35 m above the arm base, pointing forward."""
        pos, rot = self.arm_base_world()
        target = pos + rot @ np.array([0.30, 0.0, 0.35])
        yaw = self.base_pose.yaw
        orn = p.getQuaternionFromEuler([0.0, math.pi / 2, yaw])
        rest = [0.0, -0.5, -0.8, 0.0, 1.3, 0.0]
        for j, q in zip(ARM_JOINTS, rest, strict=True):
            p.resetJointState(self.arm, j, q, physicsClientId=self.cid)
        sol = rest
        for _ in range(4):
            sol_all = p.calculateInverseKinematics(
                self.arm,
                TOOL_LINK,
                target.tolist(),
                orn,
                maxNumIterations=200,
                residualThreshold=1e-5,
                physicsClientId=self.cid,
            )
            sol = list(sol_all[:6])
            for j, q in zip(ARM_JOINTS, sol, strict=True):
                p.resetJointState(self.arm, j, q, physicsClientId=self.cid)
        return [float(v) for v in sol]

    def reset_arm(self) -> None:
        """Put the arm at its ready pose at once (a harness reset, not a motion)."""
        for j, q in zip(ARM_JOINTS, self._home_q, strict=True):
            p.resetJointState(self.arm, j, q, 0.0, physicsClientId=self.cid)
        self.q_target = np.array(self._home_q)
        self._joint_velocity = np.zeros(6)
        self._apply_arm_motors()
        self._set_gripper_joints(1.0)

    def _apply_arm_motors(self, dq: npt.NDArray[np.float64] | None = None) -> None:
        """Set the joint velocity feed-forward (acceleration-limited) and refresh gravity compensation."""
        wanted = np.zeros(6) if dq is None else dq
        step = self.config.joint_max_accel * self.config.dt * self.config.arm_control_every
        self._joint_velocity = self._joint_velocity + np.clip(wanted - self._joint_velocity, -step, step)
        states = p.getJointStates(self.arm, list(ARM_JOINTS) + list(GRIPPER_JOINTS), physicsClientId=self.cid)
        q_all = [st[0] for st in states]
        zeros = [0.0] * len(q_all)
        gravity = p.calculateInverseDynamics(self.arm, q_all, zeros, zeros, physicsClientId=self.cid)
        self._gravity = np.asarray(gravity[:6])
        arm_q = np.asarray(q_all[:6])
        if self._servo_scale_q is None or float(np.max(np.abs(arm_q - self._servo_scale_q))) > 0.05:
            # The inertia changes slowly with the pose: refresh the scale when a joint moved 0.05 rad.
            mass = np.asarray(p.calculateMassMatrix(self.arm, q_all, physicsClientId=self.cid))[:3, :3]
            cfg = self.config
            self._servo_scale = servo_gain_scale(
                mass, cfg.joint_kp[:3], cfg.joint_kd[:3], cfg.dt, cfg.servo_step_index_max
            )
            self._servo_scale_q = arm_q

    def _apply_arm_torques(self) -> None:
        """The joint servo, every physics step: tau = g(q) + Kp (q* - q) + Kd (dq* - dq), clipped."""
        cfg = self.config
        states = p.getJointStates(self.arm, list(ARM_JOINTS), physicsClientId=self.cid)
        q = np.array([st[0] for st in states])
        qd = np.array([st[1] for st in states])
        self.q_target = self.q_target + self._joint_velocity * cfg.dt
        lag = cfg.max_joint_lag
        self.q_target = q + np.clip(self.q_target - q, -lag, lag)  # anti-windup
        # Shoulder and elbow gains scaled down where the arm's pose would make this explicit PD chatter.
        gain_scale = np.ones(6)
        gain_scale[:3] = self._servo_scale
        kp = np.asarray(cfg.joint_kp) * gain_scale
        kd = np.asarray(cfg.joint_kd) * gain_scale
        limit = np.asarray(ARM_MAX_TORQUE)
        if self.grasp:
            # Hooked, the shoulder yields (the xArm's compliant mode) so a swinging leaf can pull the
            # hook sideways; every other joint stays stiff.
            self.q_target[0] = q[0]
            limit = limit.copy()
            limit[0] = cfg.hooked_shoulder_torque
        tau = self._gravity + kp * (self.q_target - q) + kd * (self._joint_velocity - qd)
        tau = np.clip(tau, -limit, limit)
        # Shoulder and elbow: this PD on torque (the current rises with how hard they are held back).
        # Wrist: pybullet's velocity motor (its small inertias make an explicit PD stiff to integrate);
        # its torque is read back after the step.
        p.setJointMotorControlArray(
            self.arm,
            list(ARM_JOINTS[:3]),
            p.TORQUE_CONTROL,
            forces=tau[:3].tolist(),
            physicsClientId=self.cid,
        )
        wrist_limit = list(ARM_MAX_TORQUE[3:])
        if self.grasp and not self.base_twist.is_zero():
            # Pulling or pushing on the hook, the wrist's roll yields too: the handle may twist in the hook.
            self.q_target[5] = q[5]
            wrist_limit[2] = cfg.hooked_wrist_torque
        wrist_v = self._joint_velocity[3:] + cfg.wrist_gain * (self.q_target[3:] - q[3:])
        p.setJointMotorControlArray(
            self.arm,
            list(ARM_JOINTS[3:]),
            p.VELOCITY_CONTROL,
            targetVelocities=wrist_v.tolist(),
            forces=wrist_limit,
            physicsClientId=self.cid,
        )
        self._tau = tau

    def _set_gripper_joints(self, opening: float) -> None:
        angle = 0.85 * (1.0 - opening)
        p.setJointMotorControlArray(
            self.arm,
            list(GRIPPER_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[angle] * 6,
            forces=[5.0] * 6,
            physicsClientId=self.cid,
        )

    # ---- commands from the backends --------------------------------------------------------------

    def command_base(self, twist: BodyTwist, hold_s: float | None = None) -> None:
        self._base_cmd = twist
        hold = self.config.base_watchdog_s if hold_s is None else hold_s
        self._base_cmd_until = self.step_count + round(hold * self.config.physics_hz)

    def command_ee(self, twist: Twist3D, frame: str, duration_s: float) -> None:
        self._ee_twist = np.array(twist, dtype=float)
        self._ee_frame = frame
        self._ee_until = self.step_count + round(duration_s * self.config.physics_hz)

    def stop_arm(self) -> None:
        self._ee_twist = np.zeros(6)
        self._ee_until = self.step_count
        self.q_target = self._arm_q()

    def tcp_world(self) -> tuple[Vec3, npt.NDArray[np.float64]]:
        pos, orn = self._link_frame(self.arm, TOOL_LINK)
        rot = _quat_to_matrix(orn)
        return np.asarray(pos) + rot[:, 2] * self.config.tcp_offset, rot

    def ee_pose_arm_frame(self) -> Pose3D:
        pos, rot = self.tcp_world()
        bpos, brot = self.arm_base_world()
        local = brot.T @ (pos - bpos)
        qx, qy, qz, qw = _matrix_to_quat(brot.T @ rot)
        return Pose3D(float(local[0]), float(local[1]), float(local[2]), qx, qy, qz, qw)

    def _arm_q(self) -> npt.NDArray[np.float64]:
        return np.array(
            [s[0] for s in p.getJointStates(self.arm, list(ARM_JOINTS), physicsClientId=self.cid)]
        )

    # ---- grasp -------------------------------------------------------------------------------------

    def set_gripper(self, opening: float) -> None:
        was_open = self.gripper_opening > 0.5
        self.gripper_opening = opening
        self._set_gripper_joints(opening)
        if opening <= 0.5 and was_open:
            self._try_grasp()
        elif opening > 0.5:
            self.release_grasp()

    def handle_axis_world(self) -> tuple[Vec3, Vec3, float]:
        """The graspable segment: centre, unit direction and half length, in world coordinates."""
        s = self.spec
        so = s.handle_standoff
        if s.mesh is not None:
            _, orn = self._link_frame(self.obj, self.handle_link)
            centre = self.object_point_world(self.handle_link, s.mesh.handle_centre)
            direction = _quat_to_matrix(orn) @ np.asarray(s.mesh.handle_direction)
            return centre, direction, s.mesh.handle_half_length
        if s.category == "A":
            centre_local = (-so, s.lever_dir * s.handle_length / 2.0, 0.0)
            direction_local, half = (0.0, 1.0, 0.0), s.handle_length / 2.0
        elif s.category in {"B", "C"}:
            centre_local, direction_local, half = (-so, 0.0, 0.0), (0.0, 0.0, 1.0), s.handle_length / 2.0
        else:
            centre_local, direction_local, half = (-so, 0.0, 0.0), (0.0, 1.0, 0.0), s.handle_length / 2.0
        _, orn = self._link_frame(self.obj, self.handle_link)
        centre = self.object_point_world(self.handle_link, centre_local)
        direction = _quat_to_matrix(orn) @ np.asarray(direction_local)
        return centre, direction, half

    def best_grasp_world(self) -> Vec3:
        s = self.spec
        best = s.best_grasp_point()
        nominal = s.nominal_grasp_point()
        centre, direction, _ = self.handle_axis_world()
        along = (best[1] - nominal[1]) if s.grasp_axis()[1] else (best[2] - nominal[2])
        return centre + direction * along

    def _try_grasp(self) -> None:
        """Close the hook: a grasp forms if the hook centre is on the handle; its strength falls with
        the distance from the handle's best grasp point."""
        tcp, _rot = self.tcp_world()
        centre, direction, half = self.handle_axis_world()
        rel = tcp - centre
        along = float(rel @ direction)
        radial = float(np.linalg.norm(rel - along * direction))
        reach = half + 0.01
        if self.spec.category == "A" and along * -self.spec.lever_dir > 0.0:
            reach = half + 0.03  # past a lever's root the hook still closes round its neck and rosette
        if radial > self.config.grasp_capture_radius or abs(along) > reach:
            log.debug("hook closed on nothing (radial %.3f m, along %.3f m of %.3f)", radial, along, half)
            return
        miss = float(np.linalg.norm(tcp - self.best_grasp_world()))
        quality = max(0.25, 1.0 - (miss / 0.05) ** 2)
        force = self.config.grasp_force * quality
        self._make_anchors(tcp, force)
        self.grasp_lost = False
        log.debug("hook grasp formed: quality %.2f, %.0f N per anchor", quality, force)

    def _make_anchors(self, tcp: Vec3, force: float) -> None:
        """Two force-bounded point constraints, above and below the hook centre."""
        hpos, horn = self._com_frame(self.obj, self.handle_link)
        hrot = _quat_to_matrix(horn)
        lpos, lorn = self._com_frame(self.arm, TOOL_LINK)
        lrot = _quat_to_matrix(lorn)
        self.grasp = []
        self._grasp_child = []
        self._grasp_parent = []
        self._grasp_max_force = force
        for sign in (1.0, -1.0):
            anchor = tcp + np.array([0.0, 0.0, sign * self.config.grasp_spacing])
            parent_local = lrot.T @ (anchor - np.asarray(lpos))
            child_local = hrot.T @ (anchor - np.asarray(hpos))
            cid = p.createConstraint(
                self.arm,
                TOOL_LINK,
                self.obj,
                self.handle_link,
                p.JOINT_POINT2POINT,
                [0, 0, 0],
                parent_local.tolist(),
                child_local.tolist(),
                physicsClientId=self.cid,
            )
            p.changeConstraint(cid, maxForce=force, physicsClientId=self.cid)
            self.grasp.append(cid)
            self._grasp_parent.append(tuple(parent_local))
            self._grasp_child.append(tuple(child_local))

    def _anchor_tilt(self) -> float:
        """Angle (rad) between the hook's anchor pair and the vertical."""
        _, lorn = self._com_frame(self.arm, TOOL_LINK)
        lrot = _quat_to_matrix(lorn)
        d = lrot @ (np.asarray(self._grasp_parent[0]) - np.asarray(self._grasp_parent[1]))
        return math.acos(max(-1.0, min(1.0, float(d[2]) / (float(np.linalg.norm(d)) or 1.0))))

    def _reseat_grasp(self) -> None:
        force = self._grasp_max_force
        for cid in self.grasp:
            p.removeConstraint(cid, physicsClientId=self.cid)
        tcp, _ = self.tcp_world()
        self._make_anchors(tcp, force)

    def release_grasp(self) -> None:
        for cid in self.grasp:
            p.removeConstraint(cid, physicsClientId=self.cid)
        self.grasp = []
        self._grasp_child = []
        self._grasp_parent = []

    @property
    def grasped(self) -> bool:
        return bool(self.grasp)

    def _anchor_errors(self) -> list[Vec3]:
        """Per anchor: handle-side point minus hook-side point, world frame."""
        lpos, lorn = self._com_frame(self.arm, TOOL_LINK)
        lrot = _quat_to_matrix(lorn)
        hpos, horn = self._com_frame(self.obj, self.handle_link)
        hrot = _quat_to_matrix(horn)
        out = []
        for parent, child in zip(self._grasp_parent, self._grasp_child, strict=True):
            a = np.asarray(lpos) + lrot @ np.asarray(parent)
            b = np.asarray(hpos) + hrot @ np.asarray(child)
            out.append(b - a)
        return out

    # ---- stepping ----------------------------------------------------------------------------------

    def step(self) -> None:
        cfg = self.config
        self._step_base()
        if self.step_count % cfg.arm_control_every == 0:
            self._step_arm(cfg.dt * cfg.arm_control_every)
        self._object_forces()
        self._apply_arm_torques()
        p.stepSimulation(physicsClientId=self.cid)
        self.step_count += 1
        if self.grasp and not self.base_twist.is_zero() and self._anchor_tilt() > 0.15:
            # A hook has play: once the pull starts it settles upright on the (turned) handle.
            self._reseat_grasp()
        if self.grasp:
            errors = self._anchor_errors()
            if max(float(np.linalg.norm(e)) for e in errors) > cfg.slip_distance:
                log.debug("hook grasp slipped")
                self.release_grasp()
                self.grasp_lost = True
        self.max_opening = max(self.max_opening, self.opening())
        for hook in self.step_hooks:
            hook()
        if self.step_count % cfg.current_report_every == 0:
            wrist = [
                st[3] for st in p.getJointStates(self.arm, list(ARM_JOINTS[3:]), physicsClientId=self.cid)
            ]
            torques = self._tau[:3].tolist() + wrist
            self.last_currents = tuple(t / k for t, k in zip(torques, cfg.torque_constants, strict=True))
            self.last_currents_ns = self.now_ns()
            if self.on_currents is not None:
                self.on_currents(self.last_currents_ns, self.last_currents)

    def now_ns(self) -> int:
        return round(self.step_count * 1e9 / self.config.physics_hz)

    def _step_base(self) -> None:
        cfg = self.config
        dt = cfg.dt
        cmd = self._base_cmd if self.step_count < self._base_cmd_until else BodyTwist()
        cur = self.base_twist
        dl = cfg.base_max_linear_accel * dt
        da = cfg.base_max_angular_accel * dt
        vx = cur.vx + max(-dl, min(dl, cmd.vx - cur.vx))
        vy = cur.vy + max(-dl, min(dl, cmd.vy - cur.vy))
        wz = cur.wz + max(-da, min(da, cmd.wz - cur.wz))
        self.base_twist = BodyTwist(vx, vy, wz)
        if self.base_twist.is_zero():
            return
        bp = self.base_pose
        mid = bp.yaw + 0.5 * wz * dt  # midpoint heading for the planar integration
        c, s = math.cos(mid), math.sin(mid)
        self.base_pose = Pose2D(
            bp.x + (c * vx - s * vy) * dt, bp.y + (s * vx + c * vy) * dt, wrap_angle(bp.yaw + wz * dt)
        )
        self._place_robot()

    def _step_arm(self, dt: float) -> None:
        cfg = self.config
        q = self._arm_q()
        active = self.step_count < self._ee_until
        need = active or bool(self.grasp)
        if not need:
            self._apply_arm_motors()
            return
        _bpos, brot = self.arm_base_world()
        v = np.zeros(6)
        if active:
            twist = self._ee_twist
            if self._ee_frame == "tool":
                _, trot = self.tcp_world()
                v[:3] = trot @ twist[:3]
                v[3:] = trot @ twist[3:]
            else:
                v[:3] = brot @ twist[:3]
                v[3:] = brot @ twist[3:]
        all_q = [
            s[0]
            for s in p.getJointStates(
                self.arm, list(ARM_JOINTS) + list(GRIPPER_JOINTS), physicsClientId=self.cid
            )
        ]
        zeros = [0.0] * len(all_q)
        # calculateJacobian takes the point in the link's centre-of-mass frame.
        tcp, _ = self.tcp_world()
        cpos, corn = self._com_frame(self.arm, TOOL_LINK)
        local = _quat_to_matrix(corn).T @ (tcp - np.asarray(cpos))
        jl, ja = p.calculateJacobian(
            self.arm, TOOL_LINK, local.tolist(), all_q, zeros, zeros, physicsClientId=self.cid
        )
        J = np.vstack([np.asarray(jl)[:, :6], np.asarray(ja)[:, :6]])
        lam2 = cfg.dls_damping**2
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), v)  # dq = Jᵀ (J Jᵀ + λ² I)⁻¹ v
        # Like the arm's controller, never drive a joint into its limit.
        near_upper = (q > self._q_upper - 0.05) & (dq > 0.0)
        near_lower = (q < self._q_lower + 0.05) & (dq < 0.0)
        dq[near_upper | near_lower] = 0.0
        self._apply_arm_motors(dq)


def servo_gain_scale(
    mass: npt.NDArray[np.float64], kp: Sequence[float], kd: Sequence[float], dt: float, index_max: float
) -> float:
    """The factor (<= 1) on a PD servo's gains that keeps it stable when its torque is computed once per
    physics step of `dt` from the state at the step's start.

    For the joints' inertia `mass` (M), the stiffest mode has a = λmax(M⁻¹ Kd) dt and b = λmax(M⁻¹ Kp) dt²;
    such an explicit step overshoots and alternates sign once a + b/2 reaches 2 (for a scalar joint the
    step's characteristic polynomial z² - (2 - a - b) z + (1 - a) then has its root at z = -1). A
    folded arm's inertia along that mode is small, so its servo chattered at full torque, with nothing
    touching it, and the currents read a trip at rest.
    Scaling both gains by s keeps a + b/2 <= `index_max`: s = min(1, index_max / (a + b/2)).
    """
    a = _max_mode(mass, kd) * dt
    b = _max_mode(mass, kp) * dt * dt
    index = a + b / 2.0
    return 1.0 if index <= index_max else index_max / index


def _max_mode(mass: npt.NDArray[np.float64], gains: Sequence[float]) -> float:
    """λmax(M⁻¹ K) for a positive-definite M and diagonal K >= 0: the symmetric K^½ M⁻¹ K^½'s largest."""
    root = np.diag(np.sqrt(np.asarray(gains, dtype=float)))
    return float(np.linalg.eigvalsh(root @ np.linalg.solve(mass, root))[-1])


def _matrix_to_quat(m: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    tr = float(m[0, 0] + m[1, 1] + m[2, 2])
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    if m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        return (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    if m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        return ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
    return ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
