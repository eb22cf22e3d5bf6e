"""Ranger Mini 2 kinematics as pure functions: body twist -> (mode, 0x111 fields), feedback -> body twist.

Spec ranger-mini-2-can.md §3 (odometry) and §4 (twist-to-mode mapping, after ranger_ros2 for Mini V2).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

from agent.base.ranger_codec import MotionMode, MotionState
from agent.types import BodyTwist, Pose2D

WHEELBASE = 0.494  # m, L
TRACK = 0.364  # m, W
MIN_TURN_RADIUS = 0.4764  # m; the radius at the 0.6981 rad inner-angle limit
MAX_ACKERMANN_STEER = 0.6981  # rad (40°), inner wheel
MAX_PARALLEL_STEER = 1.570  # rad
MAX_SPIN_RATE = 4.8  # rad/s
SPIN_RIM_RADIUS = 0.5 * math.hypot(WHEELBASE, TRACK)  # m, r = ½·√(L²+W²) ≈ 0.3068

# Where the RM2 firmware reads the spin rate (UNCONFIRMED, ugv_sdk issue #8 / PR #10):
#   "angular": yaw rate in B2-B3 (ugv_sdk and ranger_ros2; the default);
#   "lateral_rim_speed": wheel rim speed wz·r in B4-B5 (the open PR's reading);
#   "both": both fields filled.
SpinField = Literal["angular", "lateral_rim_speed", "both"]
# What the firmware does with a negative speed in parallel mode (UNCONFIRMED, ranger_ros2 #23). Each
# reading is used both ways, to command and to read 0x221 back, so that a loop closed on this odometry
# never sees one axis inverted:
#   "geometric": the body moves at speed·(cosφ, sinφ) whatever the sign (the §3 and §4 model, which
#             ranger_ros2's own odometry and the emulator follow; the default);
#   "negate": a negative speed moves it at speed·(cosφ, −sinφ), the reading under which ranger_ros2's
#             heading negation for vx < 0 gives the requested twist. ranger_ros2's rule at vx = 0 (the
#             heading's sign from the last vx, the speed's from vy) fits neither reading, so it is not
#             copied: at vx = 0 the speed's sign follows the last non-zero vx in both.
ParallelReverse = Literal["geometric", "negate"]


class WireMotion(NamedTuple):
    """One motion command as the base sees it: the mode and the four 0x111 fields (SI)."""

    mode: MotionMode
    linear: float  # m/s
    angular: float  # rad/s
    lateral: float  # m/s
    steering: float  # rad


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _sign(value: float) -> float:
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


def twist_to_wire(
    twist: BodyTwist,
    *,
    current_mode: MotionMode,
    last_nonzero_vx_sign: float = 1.0,
    spin_field: SpinField = "angular",
    parallel_reverse: ParallelReverse = "geometric",
) -> WireMotion:
    """Pick a mode and fill 0x111 for `twist` (§4). A zero twist keeps `current_mode` with zeros.

    In parallel mode the result is the inverse of `wire_to_twist` under the same `parallel_reverse`.
    """
    vx, vy, wz = twist
    if vx == 0.0 and vy == 0.0 and wz == 0.0:
        return WireMotion(current_mode, 0.0, 0.0, 0.0, 0.0)
    if vy != 0.0:
        # At vx = 0 take the limit from the side of the last non-zero vx, so that the wheels stay on
        # the side they stood on (both limits give (0, vy)) rather than swinging through 180°.
        direction = _sign(vx) if vx != 0.0 else (-1.0 if last_nonzero_vx_sign < 0.0 else 1.0)
        speed = direction * math.hypot(vx, vy)
        heading = math.atan(vy / vx) if vx != 0.0 else direction * math.copysign(math.pi / 2.0, vy)
        if parallel_reverse == "negate" and speed < 0.0:
            heading = -heading  # φ = atan(vy/vx), negated when reversing (ranger_ros2)
        return WireMotion(MotionMode.PARALLEL, speed, 0.0, 0.0, _clip(heading, MAX_PARALLEL_STEER))
    radius = abs(vx) / abs(wz) if wz != 0.0 else math.inf  # R = |vx|/|wz|
    if radius < MIN_TURN_RADIUS:
        rate = _clip(wz, MAX_SPIN_RATE)
        angular = rate if spin_field in ("angular", "both") else 0.0
        lateral = rate * SPIN_RIM_RADIUS if spin_field in ("lateral_rim_speed", "both") else 0.0
        return WireMotion(MotionMode.SPIN, 0.0, angular, lateral, 0.0)
    return WireMotion(MotionMode.DUAL_ACKERMANN, vx, 0.0, 0.0, ackermann_steering(vx, wz))


def ackermann_steering(linear: float, yaw_rate: float) -> float:
    """The inner wheel angle that turns at `yaw_rate` at speed `linear`; the inverse of the one below.

    Turns tighter than `MIN_TURN_RADIUS` are held at it (the steering limit), never switched to spin.
    """
    if linear == 0.0 or yaw_rate == 0.0:
        return 0.0
    radius = max(abs(linear) / abs(yaw_rate), MIN_TURN_RADIUS)  # R = |v|/|wz|
    inner = _sign(linear * yaw_rate) * math.atan(
        (WHEELBASE / 2.0) / (radius - TRACK / 2.0)
    )  # φi = atan((L/2)/(R−W/2))
    return _clip(inner, MAX_ACKERMANN_STEER)


def ackermann_yaw_rate(linear: float, inner_steering: float) -> float:
    """θ̇ = sgn(φ)·2v / (L/|tanφ| + W), φ the inner wheel angle (ranger_ros, §3)."""
    if inner_steering == 0.0:
        return 0.0
    return _sign(inner_steering) * 2.0 * linear / (WHEELBASE / abs(math.tan(inner_steering)) + TRACK)


def wire_to_twist(
    motion: WireMotion,
    *,
    spin_field: SpinField = "angular",
    parallel_reverse: ParallelReverse = "geometric",
) -> BodyTwist:
    """The body twist a motion command (or 0x221 feedback in that mode) means under the §3 model."""
    mode = motion.mode
    if mode is MotionMode.DUAL_ACKERMANN:
        return BodyTwist(motion.linear, 0.0, ackermann_yaw_rate(motion.linear, motion.steering))
    if mode is MotionMode.PARALLEL:
        mirrored = parallel_reverse == "negate" and motion.linear < 0.0
        return BodyTwist(
            motion.linear * math.cos(motion.steering),  # vx = v·cosφ
            # vy = v·sinφ; v·sin(−φ) where the firmware mirrors the heading when reversing
            motion.linear * math.sin(-motion.steering if mirrored else motion.steering),
            0.0,
        )
    if mode is MotionMode.SPIN:
        if spin_field == "lateral_rim_speed" or (motion.angular == 0.0 and motion.lateral != 0.0):
            return BodyTwist(0.0, 0.0, motion.lateral / SPIN_RIM_RADIUS)
        return BodyTwist(0.0, 0.0, motion.angular)
    if mode is MotionMode.SIDE_SLIP:
        return BodyTwist(0.0, motion.linear, 0.0)  # parallel with φ = π/2
    return BodyTwist()  # park


def feedback_to_twist(
    state: MotionState, mode: MotionMode, *, parallel_reverse: ParallelReverse = "geometric"
) -> BodyTwist:
    """0x221 read per mode (§4): Ackermann v and φ, parallel v and φ, spin w only."""
    motion = WireMotion(mode, state.linear, state.angular, state.lateral, state.steering)
    return wire_to_twist(motion, parallel_reverse=parallel_reverse)


def integrate_twist(pose: Pose2D, twist: BodyTwist, dt: float) -> Pose2D:
    """pose ⊕ exp(twist·dt): exact for a body twist held constant over dt."""
    vx, vy, wz = twist
    dtheta = wz * dt
    if abs(dtheta) < 1e-9:
        dx, dy = vx * dt, vy * dt
    else:
        # exp of se(2): [sinθ/ω, -(1-cosθ)/ω; (1-cosθ)/ω, sinθ/ω]·(vx, vy)
        s, c = math.sin(dtheta), math.cos(dtheta)
        dx = (s * vx - (1.0 - c) * vy) / wz
        dy = ((1.0 - c) * vx + s * vy) / wz
    return pose.compose(Pose2D(dx, dy, dtheta))


__all__ = [
    "MAX_ACKERMANN_STEER",
    "MAX_PARALLEL_STEER",
    "MAX_SPIN_RATE",
    "MIN_TURN_RADIUS",
    "SPIN_RIM_RADIUS",
    "TRACK",
    "WHEELBASE",
    "ParallelReverse",
    "SpinField",
    "WireMotion",
    "ackermann_steering",
    "ackermann_yaw_rate",
    "feedback_to_twist",
    "integrate_twist",
    "twist_to_wire",
    "wire_to_twist",
]
