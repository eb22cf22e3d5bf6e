"""The object generator and the catalogue."""

from __future__ import annotations

import pybullet as p
import pytest

from harness.catalogue import CATALOGUE, CATALOGUE_VERSION, TEST_OBJECTS, TRAINING_OBJECTS, get_object
from harness.objects import CATEGORIES, generate, to_urdf

pytestmark = [pytest.mark.sim, pytest.mark.unit]


def test_generate_is_deterministic_per_seed() -> None:
    assert generate("A", 5) == generate("A", 5)
    assert generate("A", 5) != generate("A", 6)


def test_generate_varies_parameters_across_seeds() -> None:
    widths = {round(generate("C", s).width, 4) for s in range(10)}
    hinges = {generate("C", s).hinge_side for s in range(10)}
    assert len(widths) == 10
    assert hinges == {"left", "right"}


def test_catalogue_has_three_training_and_two_test_objects_per_type() -> None:
    assert CATALOGUE_VERSION >= 1
    for category in CATEGORIES:
        assert sum(CATALOGUE[o].category == category for o in TRAINING_OBJECTS) == 3
        assert sum(CATALOGUE[o].category == category for o in TEST_OBJECTS) == 2
    assert sorted(TEST_OBJECTS) == ["A1", "A2", "B1", "B2", "C1", "C2", "D1", "D2"]


def test_test_objects_step_outside_the_training_distribution() -> None:
    train = [CATALOGUE[o] for o in TRAINING_OBJECTS]
    assert all(s.turn == "cw" for s in train if s.category in "AB")
    assert all(s.opens == "pull" for s in train)
    assert get_object("A1").turn == "ccw"  # the lever turns the other way
    assert get_object("B1").turn == "ccw"  # so does the knob

    def widest(category: str, field: str) -> float:
        return max(getattr(s, field) for s in train if s.category == category)

    assert get_object("A2").unlatch_angle > widest("A", "unlatch_angle")  # the lever turns further
    assert get_object("B2").unlatch_angle > widest("B", "unlatch_angle")
    assert get_object("C2").closer_zone > widest("C", "closer_zone")  # a longer hold-open zone
    for drawer in ("D1", "D2"):
        assert get_object(drawer).closer_zone > widest("D", "closer_zone")  # soft-close zones


def test_test_objects_keep_their_category_handle_and_a_nearby_palette() -> None:
    train = [CATALOGUE[o] for o in TRAINING_OBJECTS]
    for oid in TEST_OBJECTS:
        spec = get_object(oid)
        same = [s for s in train if s.category == spec.category]
        nearest = min(max(abs(a - b) for a, b in zip(spec.leaf_rgba, s.leaf_rgba, strict=True)) for s in same)
        assert nearest <= 0.1, oid  # a step from a training leaf of its own category
        assert spec.kind in {s.kind for s in same}


def test_unknown_object_names_the_choices() -> None:
    with pytest.raises(KeyError, match="train-A1"):
        get_object("Z9")


@pytest.mark.parametrize("object_id", ["train-A1", "B2", "C1", "train-D3"])
def test_every_kind_of_object_loads_with_base_leaf_and_handle(object_id: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "o.urdf"
    path.write_text(to_urdf(get_object(object_id)))
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        names = [p.getJointInfo(body, j, physicsClientId=cid)[12].decode() for j in range(2)]
        assert names == ["leaf", "handle"]
    finally:
        p.disconnect(cid)
