"""The arc a hinged leaf's handle travels, from what a trial recorded (the scripted close's search).

A leaf turning about a vertical hinge takes its handle round a circle in the floor plane that leaves
the closed handle point h_c along the front's normal n (the first motion of a turning leaf is square
to it). Of the circles tangent to n at h_c, one passes through h_r, where the handle was when the hook
let go: its centre is the hinge, c = h_c + r t, with t the unit vector along the front on h_r's side
and r = |d|² / (2 d·t), d = h_r - h_c (horizontal). Points and angles here are in the resetter's
frame (x, y in m; the handle's height is h_c's).

Where the trial recorded the hook's path (`ClosePlan.hook_path`), the circle is fitted to the part of it
the handle was still in the hook: a hook that slips off goes on straight with the base, and a circle
through where it ended then is no leaf's (a 0.58 m fridge door read as 1.26 m). Each path point
further than `HELD_TOLERANCE_M` from the circle fitted to the points before it ends that part.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from agent.trials.record import ClosePlan
from agent.types import Vec3

# Radii outside these are not a leaf's: a slide (r -> inf) or a handle that hardly moved.
MIN_RADIUS_M = 0.2
MAX_RADIUS_M = 1.6
# The hook's play on the handle (1-2 cm as it reseats on the turning leaf) stays inside this; a hook that
# slipped off leaves the arc at the sine of the leaf's turn per metre the base drives on.
HELD_TOLERANCE_M = 0.02
# The fit tests a path point only once the points before it came this far sideways off the closed
# normal's line: nearer, the arc's sideways travel (second order in the turn, r (1 - cos phi)) is within
# the hook's play, and a circle on either side fits (0.37 rad for a 0.58 m leaf).
FIT_MIN_SIDEWAYS_M = 0.04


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


def fitted_radius(
    points: Sequence[tuple[float, float]], closed: tuple[float, float], normal: tuple[float, float]
) -> float | None:
    """The signed radius r of the circle tangent to `normal` at `closed` (centre c = h_c + r t0, with
    t0 = (-n_y, n_x) the front's direction) that best fits `points`: on it |d|² = 2 r d·t0 (d = p - h_c),
    so least squares gives r = Σ |d_i|² (d_i·t0) / (2 Σ (d_i·t0)²). None when no point lies off the
    normal's line (a straight pull)."""
    nx, ny = normal
    num = den = 0.0
    for x, y in points:
        dx, dy = x - closed[0], y - closed[1]
        along = -ny * dx + nx * dy  # d·t0
        num += (dx * dx + dy * dy) * along
        den += along * along
    if den < 1e-12:
        return None
    return num / (2.0 * den)


def held_part(
    points: Sequence[tuple[float, float]], closed: tuple[float, float], normal: tuple[float, float]
) -> list[tuple[float, float]]:
    """The points of a handle's path up to where it left the circle fitted to the ones before it by more
    than `HELD_TOLERANCE_M` (the hook slipped off), tested from `FIT_MIN_SIDEWAYS_M` on; all of them when
    it never did."""
    nx, ny = normal
    held: list[tuple[float, float]] = []
    sideways = 0.0  # max |d·t0| over `held`
    for x, y in points:
        if sideways >= FIT_MIN_SIDEWAYS_M:
            r = fitted_radius(held, closed, normal)
            if r is not None:
                cx, cy = closed[0] - ny * r, closed[1] + nx * r  # c = h_c + r t0
                if abs(math.hypot(x - cx, y - cy) - abs(r)) > HELD_TOLERANCE_M:
                    break
        held.append((x, y))
        sideways = max(sideways, abs(-ny * (x - closed[0]) + nx * (y - closed[1])))
    return held


def handle_arc(plan: ClosePlan) -> HandleArc | None:
    """The arc through `plan`'s closed handle point, tangent to its normal, fitted to the part of the
    handle's path the hook held (`held_part`), or through its released point where the plan has no
    path; None when the plan lacks them or the radius is not a leaf's (`MIN_RADIUS_M` ..
    `MAX_RADIUS_M`)."""
    closed, normal = plan.handle_closed, plan.handle_normal
    if closed is None or normal is None:
        return None
    path = [(x, y) for x, y, _ in plan.handle_path()]
    if not path:
        released = plan.handle_released()
        if released is None:
            return None
        path = [released[:2]]
    nx, ny = normal
    held = held_part(path, (closed[0], closed[1]), normal)
    signed = fitted_radius(held, (closed[0], closed[1]), normal)
    if signed is None:
        return None
    tx, ty = (-ny, nx) if signed > 0 else (ny, -nx)  # t: the front's direction on the hinge's side
    radius = abs(signed)
    if not MIN_RADIUS_M <= radius <= MAX_RADIUS_M:
        return None
    let_go = held[-1]
    cx, cy = closed[0] + radius * tx, closed[1] + radius * ty
    ux, uy = closed[0] - cx, closed[1] - cy  # h_c - c = -r t
    sense = 1.0 if (-uy * nx + ux * ny) > 0.0 else -1.0  # d/dphi of R(sense phi) u is sense J u, along n
    vx, vy = let_go[0] - cx, let_go[1] - cy
    turned = abs(math.atan2(ux * vy - uy * vx, ux * vx + uy * vy))
    return HandleArc((cx, cy), radius, math.atan2(uy, ux), sense, turned, closed[2], (nx, ny))
