"""`handle_arc`: the circle a leaf's handle travels, from its closed point and normal and the release."""

from __future__ import annotations

import itertools
import math

import pytest

from agent.trials.handle_arc import HandleArc, handle_arc, retrace_path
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


def test_the_retrace_follows_the_arc_back_to_where_the_hook_held_it_closed() -> None:
    # The hook on the handle of a 0.66 m leaf turned 1.1 rad (the adapted policy's full pull), held
    # 3 cm out of the front while closed: the straight line back would cut the arc by its sagitta.
    arc = _leaf_arc(1.1)
    hook_closed = (0.97, 0.0)
    handle_now = arc.point(1.1)
    out = arc.front_normal(1.1)
    hook_now = (handle_now[0] + 0.03 * out[0], handle_now[1] + 0.03 * out[1])
    path = retrace_path(arc, hook_now, hook_closed, chord_rad=0.15)
    assert len(path) == math.ceil(1.1 / 0.15)
    assert path[-1] == hook_closed
    # Each waypoint is where the hook, 3 cm out of the front, is on the leaf turned back to that
    # chord's angle: on the hook's own circle about the hinge.
    steps = math.ceil(1.1 / 0.15)
    for k, (x, y) in enumerate(path, start=1):
        phi = 1.1 * (1.0 - k / steps)
        handle, normal = arc.point(phi), arc.front_normal(phi)
        rigid = (handle[0] + 0.03 * normal[0], handle[1] + 0.03 * normal[1])
        assert math.dist((x, y), rigid) < 1e-9, (k, phi)
    sagitta = 0.66 * (1.0 - math.cos(1.1 / 2))
    assert sagitta > 0.09  # what the straight line would have left to the hook's play
    assert (
        max(math.dist(a, b) for a, b in itertools.pairwise([hook_now, *path])) < math.hypot(0.66, 0.03) * 0.15
    )


def test_a_leaf_hardly_turned_or_no_chord_is_the_straight_line() -> None:
    arc = _leaf_arc(0.1)
    hook_now = arc.point(0.1)[:2]
    assert retrace_path(arc, hook_now, (0.97, 0.0), chord_rad=0.15) == [(0.97, 0.0)]
    turned = _leaf_arc(1.0)
    assert retrace_path(turned, turned.point(1.0)[:2], (0.97, 0.0), chord_rad=0.0) == [(0.97, 0.0)]


def test_a_regrasp_off_the_trials_hold_fades_out_on_the_way_back() -> None:
    arc = _leaf_arc(1.0)
    handle, normal = arc.point(1.0), arc.front_normal(1.0)
    off = (0.02, -0.01)  # the re-grasp's hook 2.2 cm from where the trial's grasp would have it
    hook_now = (handle[0] + 0.03 * normal[0] + off[0], handle[1] + 0.03 * normal[1] + off[1])
    path = retrace_path(arc, hook_now, (0.97, 0.0), chord_rad=0.25)
    steps = len(path)
    for k, (x, y) in enumerate(path, start=1):
        phi = 1.0 * (1.0 - k / steps)
        h, n = arc.point(phi), arc.front_normal(phi)
        rigid = (h[0] + 0.03 * n[0], h[1] + 0.03 * n[1])
        assert math.dist((x, y), rigid) == pytest.approx(math.hypot(*off) * phi / 1.0, abs=2e-3)
    assert path[-1] == (0.97, 0.0)
