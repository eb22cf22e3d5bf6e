"""The arc a hinged leaf's handle travels, from what a trial recorded (the scripted close's search).

A leaf turning about a vertical hinge takes its handle round a circle in the floor plane through the
closed handle point h_c, centred on the hinge c. Points and angles here are in the resetter's frame
(x, y in m; the handle's height is h_c's); d = p - h_c is a point's offset from h_c (horizontal).

Where the trial recorded the hook's path (`ClosePlan.hook_path`), c is the centre of the circle through
h_c that best fits the part of the handle's path the hook held (`through_centre`): a hook that slips
off goes on straight with the base, so a path point further than `HELD_TOLERANCE_M` from the circle
fitted to the points before it ends that part (`held_part`). The hinge stands behind the handle's point
by the handle's standoff and half the leaf (4-16 % of r on the catalogue's leaves), so it is fitted, not
put on the front's line. Where only the point the hook let go at, h_r, is known (records from before
the path, or a pull too short to fit), the circle is the one tangent to the front's normal n at h_c
through h_r (`tangent_centre`): c = h_c + r t0, r = |d|² / (2 d·t0), t0 = (-n_y, n_x).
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

    @property
    def pushed(self) -> bool:
        """Whether the leaf turned away from the robot (a push door): the hook let go behind the closed
        front, (h(phi_r) - h_c)·n < 0."""
        x, y, _ = self.point(self.released_rad)
        x0, y0, _ = self.point(0.0)
        return (x - x0) * self.normal[0] + (y - y0) * self.normal[1] < 0.0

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
    points: Sequence[tuple[float, float]], closed: tuple[float, float]
) -> tuple[float, float] | None:
    """The centre of the circle through `closed` that best fits `points`: with u = c - h_c, a point on it
    has |d|² = 2 d·u, so least squares gives (Σ d_i d_iᵀ) u = ½ Σ |d_i|² d_i. None when the points lie on
    one line through h_c (the 2 x 2 system is singular)."""
    sxx = sxy = syy = bx = by = 0.0
    for x, y in points:
        dx, dy = x - closed[0], y - closed[1]
        half_sq = 0.5 * (dx * dx + dy * dy)
        sxx, sxy, syy = sxx + dx * dx, sxy + dx * dy, syy + dy * dy
        bx, by = bx + half_sq * dx, by + half_sq * dy
    det = sxx * syy - sxy * sxy
    if det < 1e-12:
        return None
    ux, uy = (syy * bx - sxy * by) / det, (sxx * by - sxy * bx) / det  # u = M⁻¹ b (Cramer)
    return (closed[0] + ux, closed[1] + uy)


def sideways_m(
    points: Sequence[tuple[float, float]], closed: tuple[float, float], normal: tuple[float, float]
) -> float:
    """How far the points came off the closed normal's line at most: max |d·t0|."""
    nx, ny = normal
    return max((abs(-ny * (x - closed[0]) + nx * (y - closed[1])) for x, y in points), default=0.0)


def held_part(
    points: Sequence[tuple[float, float]], closed: tuple[float, float], normal: tuple[float, float]
) -> list[tuple[float, float]]:
    """The points of a handle's path up to where it left the circle fitted to the ones before it
    (`through_centre`): `SLIP_POINTS` in a row further than `HELD_TOLERANCE_M` from it (the hook slipped
    off), tested once the points before came `FIT_MIN_SIDEWAYS_M` off the closed normal's line; all of
    them when it never did."""
    held: list[tuple[float, float]] = []
    off: list[tuple[float, float]] = []  # points in a row off the circle fitted to `held`
    for point in points:
        centre = (
            through_centre(held, closed) if sideways_m(held, closed, normal) >= FIT_MIN_SIDEWAYS_M else None
        )
        if (
            centre is not None
            and abs(math.dist(point, centre) - math.dist(centre, closed)) > HELD_TOLERANCE_M
        ):
            off.append(point)
            if len(off) == SLIP_POINTS:
                break
            continue
        held += off  # the hook's play, not a slip: it came back
        off = []
        held.append(point)
    return held


def handle_arc(plan: ClosePlan) -> HandleArc | None:
    """The arc through `plan`'s closed handle point fitted to the part of the handle's path the hook held
    (`held_part`, `through_centre`), or tangent to its normal through its released point where the plan
    has no path or the held part hardly came off the normal's line; None when the plan lacks them, or
    the radius is not a leaf's (`MIN_RADIUS_M` .. `MAX_RADIUS_M`)."""
    closed, normal = plan.handle_closed, plan.handle_normal
    if closed is None or normal is None:
        return None
    h_c = (closed[0], closed[1])
    path = [(x, y) for x, y, _ in plan.handle_path()]
    if not path:
        released = plan.handle_released()
        if released is None:
            return None
        path = [released[:2]]
    held = held_part(path, h_c, normal)
    centre = through_centre(held, h_c) if sideways_m(held, h_c, normal) >= FIT_MIN_SIDEWAYS_M else None
    if centre is None:
        centre = tangent_centre(held[-1:], h_c, normal)
    if centre is None:
        return None
    radius = math.dist(centre, h_c)
    if not MIN_RADIUS_M <= radius <= MAX_RADIUS_M:
        return None
    ux, uy = h_c[0] - centre[0], h_c[1] - centre[1]  # h_c - c
    vx, vy = held[-1][0] - centre[0], held[-1][1] - centre[1]  # where the hook let go, from c
    cross = ux * vy - uy * vx
    sense = 1.0 if cross > 0.0 else -1.0  # the way the leaf turned from h_c to where the hook let go
    turned = abs(math.atan2(cross, ux * vx + uy * vy))
    return HandleArc(centre, radius, math.atan2(uy, ux), sense, turned, closed[2], normal)
