"""Measurement and command types shared by the device families, the primitives and the learner.

SI units throughout (m, rad, s, A). Frames are named in the docstrings: `base` is the mobile base's
body frame (x forward, y left, z up, REP-103), `odom` the fixed frame the base started in.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple


class Pose2D(NamedTuple):
    """An SE(2) pose: position in m, heading in rad."""

    x: float
    y: float
    yaw: float

    def compose(self, other: Pose2D) -> Pose2D:
        """`self ⊕ other`: `other` expressed in `self`'s frame, returned in the parent frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.yaw + other.yaw),
        )

    def inverse(self) -> Pose2D:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.yaw))

    def relative_to(self, origin: Pose2D) -> Pose2D:
        """This pose expressed in `origin`'s frame: `origin⁻¹ ⊕ self`."""
        return origin.inverse().compose(self)

    def apply(self, point: tuple[float, float, float]) -> tuple[float, float, float]:
        """A point given in this pose's frame, in the parent frame (p' = t + R(yaw) p); z unchanged."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y, z = point
        return (self.x + c * x - s * y, self.y + s * x + c * y, z)


class BodyTwist(NamedTuple):
    """A planar body-frame velocity of the base: vx, vy in m/s, wz in rad/s (CCW positive)."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def is_zero(self) -> bool:
        return self.vx == 0.0 and self.vy == 0.0 and self.wz == 0.0


ZERO_BODY_TWIST = BodyTwist()


class Twist3D(NamedTuple):
    """An end-effector velocity: linear m/s and angular rad/s (roll, pitch, yaw rates about x, y, z)."""

    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    wx: float = 0.0
    wy: float = 0.0
    wz: float = 0.0

    def is_zero(self) -> bool:
        return not any(self)


ZERO_TWIST_3D = Twist3D()


class Pose3D(NamedTuple):
    """A rigid pose: position in m and orientation as a unit quaternion (x, y, z, w)."""

    x: float
    y: float
    z: float
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    qw: float = 1.0


def wrap_angle(angle: float) -> float:
    """Map an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


Vec3 = tuple[float, float, float]  # a point (m) or a direction; its frame is in the name using it


# `GraspTarget.source` of a slide's handle that the scripted close found on the line it came out along.
RETRACE_SOURCE = "retrace"


class GraspTarget(NamedTuple):
    """Where to grasp, in the mobile base frame: the handle point and the door's unit normal.

    `n_base` points out of the door towards the robot. `source` says where it came from
    ("perception", or "privileged" when the simulator supplied it from object geometry).
    """

    p_base: tuple[float, float, float]
    n_base: tuple[float, float, float]
    source: str


class PrimitiveType(enum.IntEnum):
    """The constrained primitive types C_i (system.md, Action space); values are class indices."""

    UNLOCK = 0  # (0, 0, v_z, v_yaw, 0, 0, 0, 0, 0): press and turn a lever
    ROTATE = 1  # (0, 0, 0, v_yaw, 0, 0, 0, 0, 0): turn a knob
    OPEN = 2  # (0, 0, 0, 0, 0, 0, V_x, 0, 0): drive the base forward or backward


class Widening(NamedTuple):
    """How far one draw reaches beyond the policy's own distribution (the loop's widened search after
    an iteration without a success, `LoopConfig.type_exploration_floor` and `sign_flip_probability`).

    `type_floor` eps: each step's type from `(1 - eps) pi_phi + eps / K`. `sign_flip` p: each primitive
    parameter's sign flipped with probability p after it is drawn (push for pull, ccw for cw). Both 0:
    the policy's own draw. `tripped`: (step, type, sign) of the primitives that safety trips cut short
    in the iteration before; a drawn parameter that repeats one is flipped with `tripped_flip` instead
    of p (a direction that tripped is the likelier wrong one). `grasp_lateral_flip`: the grasp offset's
    lateral component (door frame y) negated with this probability, so the hook also tries the
    handle's other end (a lever's hub lies on the side it does not point to). `tripped_type_avoid`: a
    step whose drawn type is one that a trip cut short there in the iteration before is drawn again
    from the other types with this probability (a cabinet read as a lever door trips on every unlock).
    """

    type_floor: float = 0.0
    sign_flip: float = 0.0
    tripped: tuple[tuple[int, PrimitiveType, float], ...] = ()
    tripped_flip: float = 0.0
    grasp_lateral_flip: float = 0.0
    tripped_type_avoid: float = 0.0

    @property
    def widens(self) -> bool:
        flips = self.sign_flip > 0.0 or self.flips_tripped or self.grasp_lateral_flip > 0.0
        return self.type_floor > 0.0 or flips or self.avoids_tripped_types

    @property
    def flips_tripped(self) -> bool:
        return self.tripped_flip > 0.0 and bool(self.tripped)

    @property
    def avoids_tripped_types(self) -> bool:
        return self.tripped_type_avoid > 0.0 and bool(self.tripped)


NO_WIDENING = Widening()
