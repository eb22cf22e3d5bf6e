"""`handle_arc`: the circle a leaf's handle travels, from its closed point and normal and the release."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.trials.handle_arc import HandleArc, handle_arc, held_part, tangent_centre, through_centre
from agent.trials.record import ClosePlan

pytestmark = [pytest.mark.unit]


def _plan(
    released: tuple[float, float, float] | None, normal: tuple[float, float] = (-1.0, 0.0)
) -> ClosePlan:
    return ClosePlan(
        hook_closed=(1.0, 0.0, 0.9),
        grasp_offset=(0.0, 0.0, 0.0),
        handle_closed=(1.0, 0.0, 0.9),
        handle_normal=normal,
        hook_released=released,
    )


@pytest.mark.parametrize("hinge_y", [-0.7, 0.7], ids=["hinge-on-the-right", "hinge-on-the-left"])
def test_the_arc_through_the_release_is_centred_on_the_hinge(hinge_y: float) -> None:
    # A 0.7 m leaf hinged at (1.0, hinge_y) that turned 1 rad towards the robot (which stands at -x).
    turned, radius = 1.0, 0.7
    side = 1.0 if hinge_y < 0 else -1.0
    released = (1.0 - radius * math.sin(turned), hinge_y + side * radius * math.cos(turned), 0.9)
    arc = handle_arc(_plan(released))
    assert arc is not None
    assert arc.centre == pytest.approx((1.0, hinge_y))
    assert arc.radius_m == pytest.approx(radius)
    assert arc.released_rad == pytest.approx(turned)
    assert arc.point(0.0) == pytest.approx((1.0, 0.0, 0.9))
    assert arc.point(turned) == pytest.approx(released)
    # The turned leaf's normal is square to the hinge-to-handle line and still faces the robot's side.
    nx, ny = arc.front_normal(turned)
    hx, hy = released[0] - 1.0, released[1] - hinge_y
    assert nx * hx + ny * hy == pytest.approx(0.0, abs=1e-9)
    assert nx < 0.0


def test_a_straight_pull_or_a_handle_that_hardly_moved_is_no_leaf() -> None:
    assert handle_arc(_plan((0.6, 0.0, 0.9))) is None  # straight out: a slide (r infinite)
    assert handle_arc(_plan((0.6, 0.02, 0.9))) is None  # r = 4 m: no leaf is that wide
    assert handle_arc(_plan((0.99, 0.05, 0.9))) is None  # r = 0.026 m: it hardly moved
    assert handle_arc(_plan(None)) is None  # a record from before, or a trip mid-pull


def _leaf_arc(turned: float, radius: float = 0.66, hinge_y: float = -0.66) -> HandleArc:
    released = (1.0 - radius * math.sin(turned), hinge_y + radius * math.cos(turned), 0.9)
    arc = handle_arc(_plan(released))
    assert arc is not None
    return arc


def _path_plan(path: list[tuple[float, float, float]]) -> ClosePlan:
    return ClosePlan(
        hook_closed=(1.0, 0.0, 0.9),
        grasp_offset=(0.0, 0.0, 0.0),
        handle_closed=(1.0, 0.0, 0.9),
        handle_normal=(-1.0, 0.0),
        hook_released=path[-1],
        hook_path=tuple(path),
    )


def _on_leaf(turned: float, radius: float, wobble_m: float = 0.0) -> tuple[float, float, float]:
    # A leaf hinged at (1.0, -radius), the robot at -x; `wobble_m` the hook's play, out along the radius.
    r = radius + wobble_m
    return (1.0 - r * math.sin(turned), -radius + r * math.cos(turned), 0.9)


def test_a_hook_that_slipped_off_and_went_on_straight_leaves_the_arc_fitted_to_where_it_held() -> None:
    # The handle in the hook (5 mm of jitter either way) to 0.9 rad, then the hook straight back
    # with the base for 30 cm: the circle through where it ended is no leaf's, the part that held is.
    radius, slipped = 0.58, 0.9
    play = np.random.default_rng(0).uniform(-0.005, 0.005, 46)
    held = [_on_leaf(k * 0.02, radius, play[k]) for k in range(46)]
    x, y, z = held[-1]
    straight = [(x - 0.01 * k, y, z) for k in range(1, 31)]
    arc = handle_arc(_path_plan(held + straight))
    assert arc is not None
    assert arc.radius_m == pytest.approx(radius, abs=0.03)  # through a first point jittered too
    assert arc.centre == pytest.approx((1.0, -radius), abs=0.03)
    assert arc.released_rad == pytest.approx(slipped, abs=0.05)
    # Through the end point alone (a record without the path) the radius is 0.8 m.
    two_point = handle_arc(_plan(straight[-1]))
    assert two_point is not None
    assert two_point.radius_m > 0.75


def test_a_path_the_hook_held_all_the_way_fits_as_its_end_point_does() -> None:
    path = [_on_leaf(k * 0.02, 0.7) for k in range(50)]
    arc, through_end = handle_arc(_path_plan(path)), handle_arc(_plan(path[-1]))
    assert arc is not None
    assert through_end is not None
    assert arc.radius_m == pytest.approx(through_end.radius_m) == pytest.approx(0.7)
    assert arc.released_rad == pytest.approx(through_end.released_rad) == pytest.approx(0.98)


def test_held_part_and_the_fits_on_their_own() -> None:
    closed, normal = (1.0, 0.0), (-1.0, 0.0)
    on_arc = [_on_leaf(k * 0.05, 0.5)[:2] for k in range(12)]
    assert tangent_centre(on_arc, closed, normal) == pytest.approx((1.0, -0.5))
    assert through_centre(on_arc, closed) == pytest.approx((1.0, -0.5))
    assert tangent_centre([(0.8, 0.0), (0.6, 0.0)], closed, normal) is None  # straight out: no circle
    assert through_centre([(0.8, 0.0), (0.6, 0.0)], closed) is None
    off = [*on_arc, (on_arc[-1][0] - 0.05, on_arc[-1][1])]
    assert held_part(off, normal) == on_arc
    # Near the normal line a circle on either side fits within the play: nothing there ends the part.
    near = [(0.98, 0.0), (0.9, 0.03), (0.8, -0.03), (0.7, 0.0)]
    assert held_part(near, normal) == near


def test_a_hinge_behind_the_front_is_fitted_where_it_is() -> None:
    # The hinge 7 cm behind the handle's point (its standoff and half the leaf): the circle through
    # h_c is no longer tangent to the front's normal there, and a tangent fit reads the leaf short.
    hinge = (1.07, -0.58)
    r = math.dist(hinge, (1.0, 0.0))
    a0 = math.atan2(0.0 - hinge[1], 1.0 - hinge[0])
    path = [
        (hinge[0] + r * math.cos(a0 + k * 0.02), hinge[1] + r * math.sin(a0 + k * 0.02), 0.9)
        for k in range(45)
    ]
    arc = handle_arc(_path_plan(path))
    assert arc is not None
    assert arc.centre == pytest.approx(hinge, abs=1e-6)
    assert arc.radius_m == pytest.approx(r)
    assert arc.released_rad == pytest.approx(0.88)
    through_end = handle_arc(_plan(path[-1]))
    assert through_end is not None
    assert through_end.radius_m < r - 0.05


def test_a_push_door_turns_away_on_its_arc() -> None:
    # The leaf swings away from the robot (+x): the arc's points go that way too.
    path = [(1.0 + 0.6 * math.sin(k * 0.02), -0.6 + 0.6 * math.cos(k * 0.02), 0.9) for k in range(40)]
    arc = handle_arc(_path_plan(path))
    assert arc is not None
    assert arc.radius_m == pytest.approx(0.6)
    assert arc.point(arc.released_rad) == pytest.approx(path[-1])
    assert arc.point(0.3)[0] > 1.0
    # the leaf's normal turns with it, still on the robot's side of the leaf
    nx, ny = arc.front_normal(arc.released_rad)
    hx, hy = path[-1][0] - arc.centre[0], path[-1][1] - arc.centre[1]
    assert nx * hx + ny * hy == pytest.approx(0.0, abs=1e-9)


def test_the_hook_off_the_handle_point_still_fits_the_hinge_and_the_handles_radius() -> None:
    # The hook holds a lever 6 cm nearer the hinge than perception's handle point (an unlock turned it
    # down the lever before the swing): its path circles the hinge on a smaller circle, and the
    # handle's arc is the hinge's circle through h_c.
    hinge, hook_radius = (1.0, -0.58), 0.52
    path = [
        (1.0 - hook_radius * math.sin(k * 0.02), -0.58 + hook_radius * math.cos(k * 0.02), 0.9)
        for k in range(45)
    ]
    plan = dataclasses.replace(_path_plan(path), hook_closed=(1.0, -0.06, 0.9))
    arc = handle_arc(plan)
    assert arc is not None
    assert arc.centre == pytest.approx(hinge, abs=1e-6)
    assert arc.radius_m == pytest.approx(0.58)
    assert arc.released_rad == pytest.approx(0.88)
    assert arc.point(0.0) == pytest.approx((1.0, 0.0, 0.9))
