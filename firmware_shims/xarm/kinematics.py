"""Forward kinematics and a damped-least-squares Jacobian step for the xArm 6, from its URDF.

The geometry (joint origins and axes) is read from the URDF that ships with `pybullet_data`
(`xarm/xarm6_with_gripper.urdf`), so the mock and the pybullet harness share one arm.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Matrix = NDArray[np.float64]

ARM_JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")


def default_urdf_path() -> Path:
    import pybullet_data  # noqa: PLC0415  (only the mock needs pybullet_data)

    return Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_with_gripper.urdf"


def rpy_matrix(roll: float, pitch: float, yaw: float) -> Matrix:
    """URDF / xArm convention: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(rot: Matrix) -> tuple[float, float, float]:
    """Inverse of `rpy_matrix` (pitch in [-pi/2, pi/2])."""
    pitch = math.atan2(-rot[2, 0], math.hypot(rot[0, 0], rot[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:  # gimbal lock: put the whole rotation into yaw
        return 0.0, pitch, math.atan2(-rot[0, 1], rot[1, 1])
    return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])


def axis_angle_matrix(axis: Matrix, angle: float) -> Matrix:
    """Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2 for unit axis k."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


@dataclass(frozen=True)
class JointGeometry:
    name: str
    origin: Matrix  # 4x4 parent -> joint frame at zero angle
    axis: Matrix  # unit axis in the joint frame
    lower: float
    upper: float
    max_speed: float


def _homogeneous(rot: Matrix, xyz: Matrix) -> Matrix:
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = xyz
    return out


def load_geometry(path: Path | None = None) -> tuple[JointGeometry, ...]:
    """The six arm joints of the URDF, base to flange."""
    root = ET.parse(path or default_urdf_path()).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}  # transmissions also name joints
    out = []
    for name in ARM_JOINTS:
        elem = joints[name]
        origin = elem.find("origin")
        xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        axis_elem = elem.find("axis")
        axis = np.array(
            [float(v) for v in (axis_elem.get("xyz") if axis_elem is not None else "1 0 0").split()]
        )
        limit = elem.find("limit")
        assert limit is not None, f"URDF joint {name} has no <limit>"
        out.append(
            JointGeometry(
                name=name,
                origin=_homogeneous(rpy_matrix(*rpy), np.array(xyz)),
                axis=axis / np.linalg.norm(axis),
                lower=float(limit.get("lower", "-3.14")),
                upper=float(limit.get("upper", "3.14")),
                max_speed=float(limit.get("velocity", "3.14")),
            )
        )
    return tuple(out)


class XArm6Kinematics:
    """FK to the flange (link6 origin), geometric Jacobian, and one DLS velocity step."""

    def __init__(self, geometry: tuple[JointGeometry, ...] | None = None, damping: float = 0.02) -> None:
        self.geometry = geometry or load_geometry()
        self.damping = damping

    def frames(self, q: Matrix) -> list[Matrix]:
        """World transform of every joint frame after its rotation; the last one is the flange."""
        t = np.eye(4)
        out = []
        for joint, angle in zip(self.geometry, q, strict=True):
            t = t @ joint.origin @ _homogeneous(axis_angle_matrix(joint.axis, float(angle)), np.zeros(3))
            out.append(t)
        return out

    def flange(self, q: Matrix) -> Matrix:
        return self.frames(q)[-1]

    def pose(self, q: Matrix) -> tuple[float, float, float, float, float, float]:
        """Flange pose as the controller reports it: x, y, z in m; roll, pitch, yaw in rad."""
        t = self.flange(q)
        roll, pitch, yaw = matrix_rpy(t[:3, :3])
        return float(t[0, 3]), float(t[1, 3]), float(t[2, 3]), roll, pitch, yaw

    def jacobian(self, q: Matrix) -> Matrix:
        """6x6 geometric Jacobian of the flange in the base frame: column i = (z_i x (p - p_i), z_i)."""
        frames = self.frames(q)
        p_end = frames[-1][:3, 3]
        jac = np.zeros((6, len(frames)))
        for i, (frame, joint) in enumerate(zip(frames, self.geometry, strict=True)):
            z = frame[:3, :3] @ joint.axis
            jac[:3, i] = np.cross(z, p_end - frame[:3, 3])
            jac[3:, i] = z
        return jac

    def joint_rates(self, q: Matrix, twist: Matrix) -> Matrix:
        """qd = J^T (J J^T + lambda^2 I)^-1 v  (damped least squares, stays finite at singularities)."""
        jac = self.jacobian(q)
        jjt = jac @ jac.T + (self.damping**2) * np.eye(6)
        return np.asarray(jac.T @ np.linalg.solve(jjt, twist), dtype=np.float64)

    def clamp(self, q: Matrix) -> Matrix:
        lower = np.array([j.lower for j in self.geometry])
        upper = np.array([j.upper for j in self.geometry])
        return np.clip(q, lower, upper)
