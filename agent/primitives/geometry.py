"""Small geometry helpers for the primitives (pure numpy; quaternions as x, y, z, w): rotations, and
the chords of a leaf's arc for the close's drive back."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Matrix = npt.NDArray[np.float64]


def quat_to_matrix(qx: float, qy: float, qz: float, qw: float) -> Matrix:
    """The rotation matrix of a unit quaternion."""
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(r: Matrix) -> npt.NDArray[np.float64]:
    """The axis-angle vector (rad) of rotation matrix `r` (log map of SO(3))."""
    cos_angle = max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0))
    angle = math.acos(cos_angle)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-6:
        return 0.5 * axis  # small angles: vee(R - R^T) / 2
    if math.pi - angle < 1e-4:  # near pi the antisymmetric part vanishes: use the diagonal
        d = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        return angle * d / (np.linalg.norm(d) or 1.0)
    return angle * axis / (2.0 * math.sin(angle))


def approach_frame(approach: npt.NDArray[np.float64]) -> Matrix:
    """A tool orientation whose z-axis is `approach` (horizontalised) and whose x-axis points down."""
    a = np.array([approach[0], approach[1], 0.0])
    a = a / (np.linalg.norm(a) or 1.0)
    x = np.array([0.0, 0.0, -1.0])
    y = np.cross(a, x)
    return np.column_stack([x, y, a])


def arc_waypoints(
    centre: tuple[float, float], start: tuple[float, float], end: tuple[float, float], chord_rad: float
) -> list[tuple[float, float]]:
    """Points from `start` round `centre` to `end` in equal turns of at most `chord_rad`, `end` last
    (`start` left out): with θ the signed angle from start - c to end - c and n = ceil(|θ| / chord),
    w_k = c + ρ_k (cos(a_0 + kθ/n), sin(a_0 + kθ/n)), ρ_k = |start - c| + (k/n)(|end - c| - |start - c|),
    k = 1 .. n. One point, `end`, when the turn is within one chord."""
    if chord_rad <= 0.0:
        raise ValueError(f"chord_rad = {chord_rad}: expected > 0")
    cx, cy = centre
    ux, uy = start[0] - cx, start[1] - cy
    vx, vy = end[0] - cx, end[1] - cy
    turn = math.atan2(ux * vy - uy * vx, ux * vx + uy * vy)  # θ, in (-π, π]
    steps = math.ceil(abs(turn) / chord_rad - 1e-9)
    if steps <= 1:
        return [end]
    a0, r0, r1 = math.atan2(uy, ux), math.hypot(ux, uy), math.hypot(vx, vy)
    points = []
    for k in range(1, steps):
        f = k / steps
        rho, a = r0 + f * (r1 - r0), a0 + f * turn
        points.append((cx + rho * math.cos(a), cy + rho * math.sin(a)))
    return [*points, end]
