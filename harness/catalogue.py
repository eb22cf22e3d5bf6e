"""The versioned object catalogue: 12 training objects (3 per type) and 8 held-out test objects.

Training objects come from `generate` with the training distribution pinned where it matters (levers
and knobs turn clockwise, doors and drawers pull, short closer zones). Test objects step outside it
the way the paper's did, each by one *small* change that sampling around a BC policy finds in a few
trials, and each dressed in a moderate variation of a training object's look (same handle kind, a
palette a step away), so the type is still recognisable.

Each test object (look: a step from the training object named; change; what adaptation must change):
- A1 (train-A1): the lever unlatches counter-clockwise (it is lifted), with a short 0.22 rad throw;
  the sign of c_unlock, which BC's samples seldom take.
- A2 (train-A3): a stiffer lever that unlatches at 0.68 rad (training 0.35-0.5); a larger c_unlock.
- B1 (train-B1): the knob turns counter-clockwise, 0.3 rad; the sign of c_rotate.
- B2 (train-B2): the knob unlatches at 0.85 rad (training 0.4-0.6) on a heavier spring-loaded door;
  a larger c_rotate.
- C1 (train-C2): a heavier cabinet door with a stronger closer (3 N m over 0.25 rad); little: BC's
  pulls mostly open it.
- C2 (train-C3): a fridge with a 0.4 rad hold-open zone (training <= 0.2) and a 5 N m closer;
  slightly longer pulls.
- D1 (train-D1): a 0.16 m soft-close zone (training <= 0.06) of 10 N; slightly longer pulls.
- D2 (train-D3): a heavier, wider drawer with a 0.17 m soft-close zone; slightly longer pulls.
How BC and adaptation did on them is in docs/experiments.md.

Change anything here, or what the expert demonstrates on these objects, only together with
`CATALOGUE_VERSION` (demo sets are keyed by it). v3 replaced v2's test objects, whose distances lay so
far out that BC's samples almost never opened them; v4 (this one) has v3's objects, and the expert
opens C and D wide in its first OPEN (`harness.expert.aimed_open`), so the demos differ.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

from harness.objects import CATEGORIES, ObjectSpec, Rgba, finish, generate
from harness.openworld import WORLD_PREFIX, world_object

CATALOGUE_VERSION = 4
PARTNET_PREFIX = "partnet:"
# Objects the catalogue never held: `gen:CATEGORY:SEED` draws one from `harness.objects.generate`
# (push doors and left hinges included, unlike the catalogue's training objects). The catalogue's
# own seeds are below 100: seeds from 1000 on are fresh.
GENERATED_PREFIX = "gen:"

_TRAIN_SEEDS = {"A": (11, 12, 13), "B": (21, 22, 23), "C": (31, 32, 33), "D": (41, 42, 43)}


def _training(category: str, index: int) -> ObjectSpec:
    seed = _TRAIN_SEEDS[category][index]
    spec = generate(category, seed, object_id=f"train-{category}{index + 1}")  # type: ignore[arg-type]
    if category in ("A", "B"):
        # Clockwise handles on right-hinged pull doors: the lever points towards the hinge.
        spec = replace(spec, turn="cw", lever_points="right", hinge_side="right", opens="pull")
    if category == "C":
        spec = replace(spec, opens="pull")
    return finish(spec)


def _near(rgba: Rgba, shift: tuple[float, float, float]) -> Rgba:
    """A colour a moderate step from `rgba`: still in its category's palette, not another's."""
    r, g, b = (min(0.95, max(0.05, c + d)) for c, d in zip(rgba[:3], shift, strict=True))
    return (r, g, b, 1.0)


def _look_of(
    spec: ObjectSpec, source: ObjectSpec, shift: tuple[float, float, float], stripes: int
) -> ObjectSpec:
    """`spec` in a moderate variation of training object `source`'s look: the same handle kind and
    size class, leaf, frame and handle colours a step away, another wood grain."""
    back = (-shift[0], -shift[1], -shift[2])
    return replace(
        spec,
        kind=source.kind,
        leaf_rgba=_near(source.leaf_rgba, shift),
        frame_rgba=_near(source.frame_rgba, back),
        handle_rgba=_near(source.handle_rgba, shift),
        wall_rgba=_near(source.wall_rgba, (0.04, -0.04, 0.04)),
        stripes=stripes,
    )


def _test(category: str, index: int) -> ObjectSpec:
    oid = f"{category}{index + 1}"
    base = generate(category, 900 + 10 * ord(category) + index, object_id=oid)  # type: ignore[arg-type]
    door = {"lever_points": "right", "hinge_side": "right", "opens": "pull"}
    if category == "A":
        if index == 0:  # the lever unlatches the other way (it is lifted), with a short throw
            spec = replace(base, turn="ccw", unlatch_angle=0.22, **door)  # type: ignore[arg-type]
            spec = _look_of(spec, _training("A", 0), (-0.06, 0.05, 0.07), stripes=3)
        else:  # a stiffer lever that must turn a bit further than any training lever
            spec = replace(base, turn="cw", unlatch_angle=0.68, handle_spring=0.9, **door)  # type: ignore[arg-type]
            spec = _look_of(spec, _training("A", 2), (0.07, 0.06, -0.04), stripes=1)
    elif category == "B":
        if index == 0:  # the knob turns counter-clockwise
            spec = replace(base, turn="ccw", unlatch_angle=0.3, **door)  # type: ignore[arg-type]
            spec = _look_of(spec, _training("B", 0), (0.05, -0.06, -0.05), stripes=5)
        else:  # a knob that must turn a bit further, on a heavier spring-loaded door
            spec = replace(
                base,
                turn="cw",
                unlatch_angle=0.85,
                closer_torque=4.0,
                closer_zone=0.25,
                leaf_mass=18.0,
                **door,  # type: ignore[arg-type]
            )
            spec = _look_of(spec, _training("B", 1), (0.06, 0.07, 0.05), stripes=2)
    elif category == "C":
        if index == 0:  # a heavier cabinet door with a stronger closer
            spec = replace(
                base,
                width=0.5,
                height=0.75,
                thickness=0.025,
                bottom=0.4,
                handle_height=0.8,
                opens="pull",
                leaf_mass=4.0,
                closer_torque=3.0,
                closer_zone=0.25,
            )
            spec = _look_of(spec, _training("C", 1), (0.08, -0.06, 0.06), stripes=1)
        else:  # a fridge with a hold-open zone just past the training ones
            spec = replace(
                base,
                width=0.62,
                height=1.55,
                thickness=0.05,
                bottom=0.05,
                handle_height=1.0,
                opens="pull",
                leaf_mass=7.0,
                closer_torque=5.0,
                closer_zone=0.4,
            )
            spec = _look_of(spec, _training("C", 2), (0.07, 0.07, 0.04), stripes=0)
    elif index == 0:  # a soft-close drawer that pulls itself shut unless opened a bit further
        spec = replace(base, closer_torque=10.0, closer_zone=0.16, hinge_friction=3.0)
        spec = _look_of(spec, _training("D", 0), (0.06, 0.06, -0.06), stripes=1)
    else:  # a heavier, wider drawer with a soft-close zone
        spec = replace(
            base, width=0.62, leaf_mass=4.0, hinge_friction=4.0, closer_torque=8.0, closer_zone=0.17
        )
        spec = _look_of(spec, _training("D", 2), (-0.05, 0.06, 0.06), stripes=3)
    return finish(spec)


def _build() -> dict[str, ObjectSpec]:
    specs: dict[str, ObjectSpec] = {}
    for category in "ABCD":
        for i in range(3):
            s = _training(category, i)
            specs[s.object_id] = s
        for i in range(2):
            s = _test(category, i)
            specs[s.object_id] = s
    return specs


CATALOGUE: dict[str, ObjectSpec] = _build()
TRAINING_OBJECTS: tuple[str, ...] = tuple(k for k in CATALOGUE if k.startswith("train-"))
TEST_OBJECTS: tuple[str, ...] = tuple(k for k in CATALOGUE if not k.startswith("train-"))


def get_object(object_id: str) -> ObjectSpec:
    """The catalogue entry `object_id` (e.g. "A1", "train-C2"), a freshly drawn object
    (`gen:CATEGORY:SEED`), an open-world object (`world:CATEGORY:SEED`, `harness.openworld`), or a
    PartNet-Mobility object named by path (`partnet:DIR[:LINK]`, `harness.partnet`); `KeyError`
    naming the choices.

    This is the one place every command resolves an object name."""
    if object_id.startswith(PARTNET_PREFIX):
        return _partnet(object_id)
    if object_id.startswith(GENERATED_PREFIX):
        return _generated(object_id)
    if object_id.startswith(WORLD_PREFIX):
        return world_object(object_id)
    try:
        return CATALOGUE[object_id]
    except KeyError:
        raise KeyError(f"object {object_id!r}: expected one of {sorted(CATALOGUE)}") from None


def _generated(name: str) -> ObjectSpec:
    parts = name[len(GENERATED_PREFIX) :].split(":")
    if len(parts) != 2 or parts[0] not in CATEGORIES or not parts[1].isdigit():
        raise KeyError(f"object {name!r}: expected gen:CATEGORY:SEED, CATEGORY one of {CATEGORIES}")
    return finish(generate(parts[0], int(parts[1]), object_id=name))  # type: ignore[arg-type]


@lru_cache(maxsize=16)
def _partnet(name: str) -> ObjectSpec:
    """Load (once per process) a PartNet-Mobility object; a folder that cannot be used is `KeyError`."""
    from harness.partnet import PartNetError, PartNetOptions, load_partnet, parse_name  # noqa: PLC0415

    try:
        folder, link = parse_name(name)
        return load_partnet(folder, PartNetOptions(link=link), object_id=name)
    except PartNetError as err:
        raise KeyError(f"object {name!r}: {err}") from err
