"""The versioned object catalogue: 12 training objects (3 per type) and 8 held-out test objects.

Training objects come from `generate` with the training distribution pinned where it matters (levers
and knobs turn clockwise, doors and drawers pull, short closer zones). Test objects step outside it
the way the paper's did: a handle that turns the other way, a push door, a long hold-open or
soft-close zone that needs a longer pull, and a different look. Change anything here only together
with `CATALOGUE_VERSION`.
"""

from __future__ import annotations

from dataclasses import replace

from harness.objects import ObjectSpec, finish, generate

CATALOGUE_VERSION = 2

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


def _test(category: str, index: int) -> ObjectSpec:
    oid = f"{category}{index + 1}"
    base = generate(category, 900 + 10 * ord(category) + index, object_id=oid)  # type: ignore[arg-type]
    grey = (0.35, 0.35, 0.38, 1.0)
    if category == "A":
        if index == 0:  # the lever looks like the training ones but unlatches the other way (lifted)
            spec = replace(
                base,
                turn="ccw",
                lever_points="right",
                hinge_side="right",
                opens="pull",
                leaf_rgba=(0.2, 0.3, 0.6, 1.0),
            )
        else:  # a push door with a stiffer lever and a larger unlatch angle
            spec = replace(
                base,
                turn="cw",
                hinge_side="right",
                opens="push",
                unlatch_angle=0.6,
                handle_spring=0.9,
                leaf_rgba=(0.85, 0.85, 0.8, 1.0),
                stripes=0,
            )
    elif category == "B":
        if index == 0:  # the knob turns counter-clockwise
            spec = replace(
                base, turn="ccw", hinge_side="right", opens="pull", leaf_rgba=(0.55, 0.1, 0.1, 1.0)
            )
        else:  # a heavy spring-loaded door whose knob needs a long turn, and which must be pulled far
            spec = replace(
                base,
                turn="cw",
                hinge_side="left",
                opens="pull",
                unlatch_angle=0.8,
                closer_torque=6.0,
                closer_zone=0.45,
                leaf_mass=25.0,
                handle_rgba=(0.8, 0.7, 0.2, 1.0),
            )
    elif category == "C":
        if index == 0:  # a cabinet that opens by pushing (touch latch style)
            spec = replace(base, kind="cabinet", opens="push", leaf_rgba=(0.9, 0.9, 0.9, 1.0), stripes=0)
        else:  # a fridge with a strong closer and a long hold-open zone
            spec = replace(
                base,
                kind="fridge",
                width=0.65,
                height=1.6,
                thickness=0.05,
                bottom=0.05,
                handle_height=1.0,
                closer_torque=8.0,
                closer_zone=0.7,
                leaf_mass=12.0,
                leaf_rgba=grey,
                frame_rgba=grey,
            )
    elif index == 0:  # a soft-close drawer that pulls itself shut unless opened far
        spec = replace(base, closer_torque=25.0, closer_zone=0.27, hinge_friction=6.0)
    else:  # a heavy file drawer, low and wide, in a new colour
        spec = replace(
            base,
            width=0.7,
            height=0.3,
            bottom=0.3,
            leaf_mass=12.0,
            hinge_friction=10.0,
            closer_torque=15.0,
            closer_zone=0.25,
            leaf_rgba=(0.1, 0.4, 0.2, 1.0),
        )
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
    """The catalogue entry `object_id` (e.g. "A1", "train-C2"); `KeyError` naming the choices."""
    try:
        return CATALOGUE[object_id]
    except KeyError:
        raise KeyError(f"object {object_id!r}: expected one of {sorted(CATALOGUE)}") from None
