"""The arc a hinged leaf's handle travels, from what a trial recorded (the scripted close's search).

A leaf turning about a vertical hinge takes its handle round a circle in the floor plane that leaves
the closed handle point h_c along the front's normal n (the first motion of a turning leaf is square
to it). Of the circles tangent to n at h_c, one passes through h_r, where the handle was when the hook
let go: its centre is the hinge, c = h_c + r t, with t the unit vector along the front on h_r's side
and r = |d|² / (2 d·t), d = h_r - h_c (horizontal). Points and angles here are in the resetter's
frame (x, y in m; the handle's height is h_c's).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from agent.trials.record import ClosePlan
from agent.types import Vec3

# Radii outside these are not a leaf's: a slide (r -> inf) or a handle that hardly moved.
MIN_RADIUS_M = 0.2
MAX_RADIUS_M = 1.6


class HandleArc(NamedTuple):
    centre: tuple[float, float]  # the hinge's axis, c
    radius_m: float
    start_angle_rad: float  # direction of h_c - c
    sense: float  # +1 when the leaf opens counter-clockwise seen from above, else -1
    released_rad: float  # how far it had turned when the hook let go, phi_r >= 0
    height_m: float
    normal: tuple[float, float]  # the closed front's normal, n

    def point(self, turned_rad: float) -> Vec3:
        """The handle after the leaf turned `turned_rad`: c + r (cos a, sin a), a = a_0 + sense * phi."""
        a = self.start_angle_rad + self.sense * turned_rad
        return (
            self.centre[0] + self.radius_m * math.cos(a),
            self.centre[1] + self.radius_m * math.sin(a),
            self.height_m,
        )

    def front_normal(self, turned_rad: float) -> tuple[float, float]:
        """The leaf's normal after it turned `turned_rad`: n rotated by sense * phi."""
        c, s = math.cos(self.sense * turned_rad), math.sin(self.sense * turned_rad)
        nx, ny = self.normal
        return (c * nx - s * ny, s * nx + c * ny)


def handle_arc(plan: ClosePlan) -> HandleArc | None:
    """The arc through `plan`'s closed handle point (tangent to its normal) and its released one; None
    when the plan lacks them or the radius is not a leaf's (`MIN_RADIUS_M` .. `MAX_RADIUS_M`)."""
    released, closed, normal = plan.handle_released(), plan.handle_closed, plan.handle_normal
    if released is None or closed is None or normal is None:
        return None
    nx, ny = normal
    dx, dy = released[0] - closed[0], released[1] - closed[1]
    along = -ny * dx + nx * dy  # d·t0 with t0 = (-ny, nx), the front's direction
    if abs(along) < 1e-6:
        return None
    tx, ty = (-ny, nx) if along > 0 else (ny, -nx)  # t: the front's direction on h_r's side
    radius = (dx * dx + dy * dy) / (2.0 * abs(along))  # r = |d|² / (2 d·t)
    if not MIN_RADIUS_M <= radius <= MAX_RADIUS_M:
        return None
    cx, cy = closed[0] + radius * tx, closed[1] + radius * ty
    ux, uy = closed[0] - cx, closed[1] - cy  # h_c - c = -r t
    sense = 1.0 if (-uy * nx + ux * ny) > 0.0 else -1.0  # d/dphi of R(sense phi) u is sense J u, along n
    vx, vy = released[0] - cx, released[1] - cy
    turned = abs(math.atan2(ux * vy - uy * vx, ux * vx + uy * vy))
    return HandleArc((cx, cy), radius, math.atan2(uy, ux), sense, turned, closed[2], (nx, ny))
