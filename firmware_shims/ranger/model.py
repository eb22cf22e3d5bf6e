"""The emulator's motion hook: a `MotionModel` turns the commanded 0x111 fields into achieved motion.

The default `KinematicModel` is the per-mode kinematics of spec §3/§4 with acceleration and steering
rate limits. The pybullet harness supplies its own model (the emulator then reports what the simulated
base did).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

WHEELBASE = 0.494  # m
TRACK = 0.364  # m
SPIN_RIM_RADIUS = 0.5 * math.hypot(WHEELBASE, TRACK)  # m

STEERING_RATE = 4.0  # rad/s at which a steering motor turns its wheel (UNCONFIRMED: no RM2 figure)

DUAL_ACKERMANN, PARALLEL, SPIN, PARK, SIDE_SLIP = 0, 1, 2, 3, 4


class CommandedMotion(NamedTuple):
    """What the host asked for this tick.

    After the watchdog, in e-stop, outside CAN control and while the mode changes, the speeds are zero
    and the steering is the one last achieved: the base stops but does not re-centre its wheels.
    """

    mode: int
    linear: float  # m/s
    angular: float  # rad/s
    lateral: float  # m/s
    steering: float  # rad


class AchievedMotion(NamedTuple):
    """What the base did: the 0x221 fields it reports and its body twist (vx, vy in m/s, wz in rad/s)."""

    linear: float
    angular: float
    lateral: float
    steering: float
    vx: float
    vy: float
    wz: float


class MotionModel(Protocol):
    """Called by the emulator every tick; must return promptly."""

    def step(self, commanded: CommandedMotion, dt: float) -> AchievedMotion: ...

    def reset(self) -> None: ...


def _approach(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


@dataclass(kw_only=True)
class KinematicModel:
    """Ideal wheels with rate limits: v and w ramp at the accelerations, steering at its rate.

    From standstill the wheels first turn to the commanded angle, then roll.
    """

    linear_accel: float = 1.5  # m/s²
    angular_accel: float = 4.0  # rad/s²
    steering_rate: float = STEERING_RATE  # rad/s of the 0x221 steering angle
    aligned_within: float = 0.05  # rad: drive only once the wheels are this close to the commanded angle
    linear: float = 0.0
    angular: float = 0.0
    steering: float = 0.0

    def reset(self) -> None:
        self.linear = self.angular = self.steering = 0.0

    def step(self, commanded: CommandedMotion, dt: float) -> AchievedMotion:
        mode = commanded.mode
        target_linear, target_angular, target_steering = 0.0, 0.0, 0.0
        if mode in (DUAL_ACKERMANN, PARALLEL):
            target_linear, target_steering = commanded.linear, commanded.steering
        elif mode == SPIN:
            # Either firmware reading of the spin speed (spec §5): yaw rate in B2-B3, or rim speed in B4-B5.
            if commanded.angular != 0.0:
                target_angular = commanded.angular
            else:
                target_angular = commanded.lateral / SPIN_RIM_RADIUS
        elif mode == SIDE_SLIP:
            target_linear = commanded.lateral if commanded.lateral != 0.0 else commanded.linear
            target_steering = math.pi / 2.0
        self.steering = _approach(self.steering, target_steering, self.steering_rate * dt)
        misaligned = abs(self.steering - target_steering) > self.aligned_within
        if misaligned and self.linear == 0.0:
            target_linear = 0.0  # the wheels turn to the new heading before they roll
        self.linear = _approach(self.linear, target_linear, self.linear_accel * dt)
        self.angular = _approach(self.angular, target_angular, self.angular_accel * dt)
        if mode == DUAL_ACKERMANN:
            wz = 0.0
            if self.steering != 0.0:
                # θ̇ = sgn(φ)·2v / (L/|tanφ| + W), φ the inner angle
                wz = math.copysign(1.0, self.steering) * 2.0 * self.linear
                wz /= WHEELBASE / abs(math.tan(self.steering)) + TRACK
            return AchievedMotion(self.linear, wz, 0.0, self.steering, self.linear, 0.0, wz)
        if mode == PARALLEL:
            vx, vy = self.linear * math.cos(self.steering), self.linear * math.sin(self.steering)
            return AchievedMotion(self.linear, 0.0, 0.0, self.steering, vx, vy, 0.0)
        if mode == SPIN:
            return AchievedMotion(0.0, self.angular, 0.0, 0.0, 0.0, 0.0, self.angular)
        if mode == SIDE_SLIP:
            return AchievedMotion(self.linear, 0.0, self.linear, self.steering, 0.0, self.linear, 0.0)
        return AchievedMotion(self.linear, 0.0, 0.0, self.steering, 0.0, 0.0, 0.0)  # park


# Wheel corners, motors 1..4 drive and 5..8 steer in this order (UNCONFIRMED mapping): FL, FR, RL, RR.
CORNERS: tuple[tuple[float, float], ...] = (
    (WHEELBASE / 2, TRACK / 2),
    (WHEELBASE / 2, -TRACK / 2),
    (-WHEELBASE / 2, TRACK / 2),
    (-WHEELBASE / 2, -TRACK / 2),
)


def wheel_states(vx: float, vy: float, wz: float) -> list[tuple[float, float]]:
    """(signed speed m/s, steering angle rad in (-π/2, π/2]) of each wheel for a body twist."""
    wheels = []
    for x, y in CORNERS:
        wx, wy = vx - wz * y, vy + wz * x  # v_wheel = v + ω × r
        speed = math.hypot(wx, wy)
        if speed < 1e-9:
            wheels.append((0.0, 0.0))
            continue
        angle = math.atan2(wy, wx)
        if angle > math.pi / 2:
            angle, speed = angle - math.pi, -speed
        elif angle <= -math.pi / 2:
            angle, speed = angle + math.pi, -speed
        wheels.append((speed, angle))
    return wheels


def _fold(angle: float) -> float:
    """The same wheel heading in (-π/2, π/2] (a wheel rolling backwards covers the other half)."""
    return angle - math.pi * math.ceil((angle - math.pi / 2) / math.pi)


def wheel_angles(mode: int, steering: float) -> tuple[float, float, float, float]:
    """Steering angle of each wheel (FL, FR, RL, RR; rad) that the mode's geometry gives for `steering`.

    `steering` is the 0x221 field: the inner wheel's angle in dual-Ackermann, the common heading in
    parallel and side-slip. Spin and park ignore it: every wheel stands across its corner's radius.
    """
    if mode == DUAL_ACKERMANN:
        if steering == 0.0 or not math.isfinite(steering):
            return (0.0, 0.0, 0.0, 0.0)
        # The wheels of a unit forward speed about the ICR that this inner angle sets (spec §3, §4):
        # θ̇ = sgn(φ)·2v / (L/|tanφ| + W) puts the inner wheels at ±φ and the outer ones below it.
        wz = math.copysign(2.0, steering) / (WHEELBASE / abs(math.tan(steering)) + TRACK)
        a = [angle for _, angle in wheel_states(1.0, 0.0, wz)]
    elif mode in (PARALLEL, SIDE_SLIP):
        heading = _fold(steering) if math.isfinite(steering) else 0.0
        a = [heading] * 4
    else:
        # Spin, and park: the spec says only that park locks the wheels "in a pattern" (UNCONFIRMED
        # which); the spin pattern, an X seen from above, leaves no direction in which all four roll.
        a = [angle for _, angle in wheel_states(0.0, 0.0, 1.0)]
    return (a[0], a[1], a[2], a[3])
