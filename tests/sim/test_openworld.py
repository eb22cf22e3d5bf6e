"""Open-world objects (harness/openworld.py): the stated distribution, names, and sets that keep only
what the expert opens."""

from __future__ import annotations

import pytest

from harness.catalogue import CATALOGUE, get_object
from harness.objects import CATEGORIES, to_urdf
from harness.openworld import (
    SET_SEED_BASE,
    TRAINING_SEED_BASE,
    ExpertCheck,
    draw,
    open_world_set,
    parse_world_name,
    summary_lines,
    world_name,
)

pytestmark = pytest.mark.unit

DRAWS = 200


def test_a_name_stands_for_one_deterministic_object() -> None:
    assert get_object("world:B:17") == draw("B", 17)
    assert draw("A", 3) == draw("A", 3)
    assert draw("A", 3) != draw("A", 4)
    assert parse_world_name(world_name("D", 42)) == ("D", 42)
    for bad in ("world:E:1", "world:A", "world:A:x", "world:A:1:2"):
        with pytest.raises(KeyError, match="world:CATEGORY:SEED"):
            get_object(bad)


def test_doors_push_and_pull_hinge_both_sides_and_turn_both_ways() -> None:
    for category in ("A", "B"):
        specs = [draw(category, s) for s in range(DRAWS)]
        for field, values in (
            ("opens", {"push", "pull"}),
            ("hinge_side", {"left", "right"}),
            ("turn", {"cw", "ccw"}),
        ):
            share = {v: sum(getattr(s, field) == v for s in specs) / DRAWS for v in values}
            assert all(0.35 < p < 0.65 for p in share.values()), (category, field, share)
        assert all(0.85 <= s.handle_height <= 1.15 for s in specs)
    levers = [draw("A", s).lever_points for s in range(DRAWS)]
    assert 0.35 < levers.count("left") / DRAWS < 0.65


def test_handles_span_the_heights_buildings_hold() -> None:
    cabinets = [draw("C", s) for s in range(DRAWS)]
    drawers = [draw("D", s) for s in range(DRAWS)]
    assert min(s.handle_height for s in cabinets) < 0.55
    assert max(s.handle_height for s in cabinets) > 1.1
    assert min(s.handle_height for s in drawers) < 0.55
    assert max(s.handle_height for s in drawers) > 1.0
    for s in cabinets:  # the handle lies on the leaf
        assert s.bottom < s.handle_height < s.bottom + s.height
    assert {s.kind for s in cabinets} == {"cabinet", "fridge"}
    assert all(s.opens == "pull" for s in cabinets + drawers)


def test_every_drawn_object_builds_a_urdf() -> None:
    for category in CATEGORIES:
        for seed in range(20):
            assert "<robot" in to_urdf(draw(category, seed))


def _fake_expert(failing: set[str]) -> tuple[list[str], ExpertCheck]:
    calls: list[str] = []

    def check(name: str, trials: int) -> tuple[int, int]:
        calls.append(name)
        return (0, trials) if name in failing else (trials, 0)

    return calls, check


def test_a_set_keeps_only_what_the_expert_opens_and_reports_every_candidate() -> None:
    base = SET_SEED_BASE + 1000 * 7
    failing = {world_name("C", base), world_name("D", base + 1)}
    calls, check = _fake_expert(failing)
    world = open_world_set(7, check=check)
    assert len(world.names) == 8
    assert [parse_world_name(n)[0] for n in world.names].count("C") == 2
    assert not failing & set(world.names)
    assert len(calls) == len(set(calls)) == len(world.candidates)  # each candidate tried once
    assert world.expert_rate == (len(calls) - 2, len(calls))
    assert any(draw(*parse_world_name(n)).opens == "push" for n in world.names)
    text = "\n".join(summary_lines(world))
    assert text.count("rejected") == 2
    assert "expert accepted" in text


def test_a_set_whose_drawn_doors_all_pull_gets_a_push_door() -> None:
    def pushes(name: str) -> bool:
        return draw(*parse_world_name(name)).opens == "push"

    def no_early_push_door(name: str, trials: int) -> tuple[int, int]:
        # The expert "fails" every push door of A and the first ten B candidates' push doors, so the
        # doors kept in the ordinary draw all pull.
        category, seed = parse_world_name(name)
        early = category == "A" or seed - SET_SEED_BASE < 10
        return (0, trials) if pushes(name) and early else (trials, 0)

    world = open_world_set(0, check=no_early_push_door)
    doors = [n for n in world.names if parse_world_name(n)[0] in ("A", "B")]
    assert len(doors) == 4
    assert [pushes(n) for n in doors].count(True) == 1
    assert pushes(doors[-1])
    assert parse_world_name(doors[-1])[0] == "B"

    def never_a_push_door(name: str, trials: int) -> tuple[int, int]:
        return (0, trials) if pushes(name) else (trials, 0)

    with pytest.raises(RuntimeError, match="fewer than 1 B objects the expert opens"):
        open_world_set(0, check=never_a_push_door)


def test_training_and_held_out_sets_never_share_an_object() -> None:
    _, check = _fake_expert(set())
    held_out = set(open_world_set(3, check=check).names)
    training = open_world_set(3, check=check, training=True, per_category=4)
    assert len(training.names) == 16
    assert not held_out & set(training.names)
    assert all(parse_world_name(n)[1] >= TRAINING_SEED_BASE for n in training.names)
    assert not set(CATALOGUE) & (held_out | set(training.names))
