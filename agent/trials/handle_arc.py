"""The arc a hinged leaf's handle travels, from what a trial recorded (the scripted close's search).

A leaf turning about a vertical hinge takes every point on it round a circle in the floor plane centred
on the hinge c: the closed handle point h_c, and the hook while it holds the handle. Points and angles
here are in the resetter's frame (x, y in m; the handle's height is h_c's).

Where the trial recorded the hook's path while the base swung the leaf (`ClosePlan.hook_path`, the
OPEN primitives: an unlock or a turn moves the hook on the handle's own joint, not on the leaf's), c
is the centre of the circle through the path's first point k_0 that best fits the part of it the hook
held (`through_centre`): a hook that slips off goes on straight with the base, so `SLIP_POINTS` path
points in a row further than `HELD_TOLERANCE_M` from the circle fitted to the points before them end
that part (`held_part`). The handle's radius is then |h_c - c|, and the leaf turned by the angle the
hook went round c. The hinge stands behind the handle's point by the handle's standoff and half the
leaf, so it is fitted, not put on the front's line. Where only the point the hook let go at is known
(records from before the path, or a pull too short to fit), the circle is the one tangent to the front's
normal n at h_c through the handle's released point h_r (`tangent_centre`): c = h_c + r t0,
r = |d|² / (2 d·t0), d = h_r - h_c, t0 = (-n_y, n_x).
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
# A slip is this many path points in a row off the arc (3 cm of the base's travel at 1 cm a point): one
# point out is the play as the hook reseats.
SLIP_POINTS = 3
# The fit tests a path point only once the points before it came this far sideways off the normal's
# line through the path's first point: nearer, the arc's sideways travel (second order in the turn,
# r (1 - cos phi)) is within the hook's play, and a circle on either side fits (0.37 rad for a 0.58 m
# leaf).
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


def tangent_centre(
    points: Sequence[tuple[float, float]], closed: tuple[float, float], normal: tuple[float, float]
) -> tuple[float, float] | None:
    """The centre of the circle tangent to `normal` at `closed` that best fits `points`: c = h_c + r t0,
    where on the circle |d|² = 2 r d·t0, so least squares gives r = Σ |d_i|² (d_i·t0) / (2 Σ (d_i·t0)²).
    None when no point lies off the normal's line (a straight pull)."""
    nx, ny = normal
    num = den = 0.0
    for x, y in points:
        dx, dy = x - closed[0], y - closed[1]
        along = -ny * dx + nx * dy  # d·t0
        num += (dx * dx + dy * dy) * along
        den += along * along
    if den < 1e-12:
        return None
    r = num / (2.0 * den)
    return (closed[0] - ny * r, closed[1] + nx * r)


def through_centre(
    points: Sequence[tuple[float, float]], through: tuple[float, float]
) -> tuple[float, float] | None:
    """The centre of the circle through `through` (p_0) that best fits `points`: with u = c - p_0 and
    d = p - p_0, a point on it has |d|² = 2 d·u, so least squares gives (Σ d_i d_iᵀ) u = ½ Σ |d_i|² d_i.
    None when the points lie on one line through p_0 (the 2 x 2 system is singular)."""
    sxx = sxy = syy = bx = by = 0.0
    for x, y in points:
        dx, dy = x - through[0], y - through[1]
        half_sq = 0.5 * (dx * dx + dy * dy)
        sxx, sxy, syy = sxx + dx * dx, sxy + dx * dy, syy + dy * dy
        bx, by = bx + half_sq * dx, by + half_sq * dy
    det = sxx * syy - sxy * sxy
    if det < 1e-12:
        return None
    ux, uy = (syy * bx - sxy * by) / det, (sxx * by - sxy * bx) / det  # u = M⁻¹ b (Cramer)
    return (through[0] + ux, through[1] + uy)


def sideways_m(
    points: Sequence[tuple[float, float]], start: tuple[float, float], normal: tuple[float, float]
) -> float:
    """How far the points came off the normal's line through `start` at most: max |d·t0|."""
    nx, ny = normal
    return max((abs(-ny * (x - start[0]) + nx * (y - start[1])) for x, y in points), default=0.0)


def held_part(
    points: Sequence[tuple[float, float]], normal: tuple[float, float]
) -> list[tuple[float, float]]:
    """The points of the hook's path up to where it left the circle through the first that the ones
    before it fit (`through_centre`): `SLIP_POINTS` in a row further than `HELD_TOLERANCE_M` from it (the
    hook slipped off), tested once the points before came `FIT_MIN_SIDEWAYS_M` off the normal's line
    through the first; all of them when it never did."""
    held: list[tuple[float, float]] = []
    off: list[tuple[float, float]] = []  # points in a row off the circle fitted to `held`
    for point in points:
        first = held[0] if held else point
        centre = (
            through_centre(held, first) if sideways_m(held, first, normal) >= FIT_MIN_SIDEWAYS_M else None
        )
        if centre is not None and abs(math.dist(point, centre) - math.dist(centre, first)) > HELD_TOLERANCE_M:
            off.append(point)
            if len(off) == SLIP_POINTS:
                break
            continue
        held += off  # the hook's play, not a slip: it came back
        off = []
        held.append(point)
    return held


def handle_arc(plan: ClosePlan) -> HandleArc | None:
    """The arc of `plan`'s closed handle point about the hinge fitted to the part of the hook's path that
    held (`held_part`, `through_centre`), or tangent to its normal through its released point where the
    plan has no path or the held part hardly came off the normal's line; None when the plan lacks them,
    or the radius is not a leaf's (`MIN_RADIUS_M` .. `MAX_RADIUS_M`)."""
    closed, normal = plan.handle_closed, plan.handle_normal
    if closed is None or normal is None:
        return None
    h_c = (closed[0], closed[1])
    held = held_part([(x, y) for x, y, _ in plan.hook_path], normal)
    centre = None
    if held and sideways_m(held, held[0], normal) >= FIT_MIN_SIDEWAYS_M:
        centre = through_centre(held, held[0])
        went = (held[0], held[-1])  # the hook, from where the swing began to where it let go
    if centre is None:
        released = plan.handle_released()
        if released is None:
            return None
        centre = tangent_centre([released[:2]], h_c, normal)
        went = (h_c, released[:2])
    if centre is None:
        return None
    radius = math.dist(centre, h_c)
    if not MIN_RADIUS_M <= radius <= MAX_RADIUS_M:
        return None
    ux, uy = went[0][0] - centre[0], went[0][1] - centre[1]
    vx, vy = went[1][0] - centre[0], went[1][1] - centre[1]
    cross = ux * vy - uy * vx
    sense = 1.0 if cross > 0.0 else -1.0  # the way the leaf turned
    turned = abs(math.atan2(cross, ux * vx + uy * vy))
    start = math.atan2(h_c[1] - centre[1], h_c[0] - centre[0])
    return HandleArc(centre, radius, start, sense, turned, closed[2], normal)
