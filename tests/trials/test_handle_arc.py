"""`handle_arc`: the circle a leaf's handle travels, from its closed point and normal and the release."""

from __future__ import annotations

import math

import pytest

from agent.trials.handle_arc import HandleArc, handle_arc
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
