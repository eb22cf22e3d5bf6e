"""`arc_waypoints`: the close's drive back round a leaf's hinge in chords."""

from __future__ import annotations

import itertools
import math

import pytest

from agent.primitives.geometry import arc_waypoints

pytestmark = [pytest.mark.unit]


def test_a_turn_within_one_chord_is_one_straight_line() -> None:
    assert arc_waypoints((0.0, 0.0), (1.0, 0.0), (math.cos(0.3), math.sin(0.3)), 0.5) == [
        (math.cos(0.3), math.sin(0.3))
    ]


@pytest.mark.parametrize("sense", [1.0, -1.0], ids=["counter-clockwise", "clockwise"])
def test_a_wide_turn_goes_round_the_centre_in_equal_chords_and_ends_where_it_was_closed(sense: float) -> None:
    # A 0.58 m leaf opened 1.3 rad: back to the closed point in chords of at most 0.4 rad (4 of 0.325),
    # each straying 7.6 mm from the arc at most, where one line would stray 12 cm.
    centre, radius, opened = (1.0, -0.58), 0.58, 1.3
    start = (centre[0] + radius * math.cos(sense * opened), centre[1] + radius * math.sin(sense * opened))
    closed = (centre[0] + radius, centre[1])
    points = arc_waypoints(centre, start, closed, 0.4)
    assert len(points) == 4
    assert points[-1] == closed
    angles = [math.atan2(y - centre[1], x - centre[0]) for x, y in [start, *points]]
    steps = [b - a for a, b in itertools.pairwise(angles)]
    assert steps == pytest.approx([-sense * opened / 4] * 4)
    for x, y in points:
        assert math.hypot(x - centre[0], y - centre[1]) == pytest.approx(radius)


def test_the_radius_is_blended_from_the_hooks_to_the_closed_points() -> None:
    points = arc_waypoints((0.0, 0.0), (0.0, 0.7), (0.6, 0.0), 0.4)
    radii = [math.hypot(x, y) for x, y in points]
    assert radii == pytest.approx([0.675, 0.65, 0.625, 0.6])
    with pytest.raises(ValueError, match="chord_rad"):
        arc_waypoints((0.0, 0.0), (0.0, 0.7), (0.6, 0.0), 0.0)
