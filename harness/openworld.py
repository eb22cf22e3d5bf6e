"""Open-world objects: what buildings hold, drawn by seed, beyond the training distribution.

`harness.objects.generate` draws the *training* distribution, and the catalogue pins it further
(levers and knobs turn clockwise, doors and drawers pull, right hinges, short closer zones, handles at
0.75-1.1 m). This module draws from the distribution a robot meets in an unseen building, stated
here once (lengths in m, angles in rad, torques in N m, forces in N):

- A lever door, B knob door: push or pull (1 : 1), left or right hinge (1 : 1), the handle turns cw or
  ccw (1 : 1), a lever points left or right (1 : 1); unlatch angle A 0.2-0.7, B 0.3-0.9; handle at
  0.85-1.15; leaf 8-25 kg; closer 0-5 over 0.05-0.4.
- C cabinet or fridge (2 in 5 are fridges): pull; left or right hinge (1 : 1); handle at 0.45-1.2 (fridge
  0.9-1.2); leaf 1.5-5 kg (fridge 4-9); closer 0-5 over 0.05-0.45 (a hold-open zone beyond it).
- D drawer: handle (the front's centre) at 0.45-1.1; front 0.12-0.3 high, 0.35-0.8 wide; 1-5 kg;
  friction 1-5; soft-close 0-10 over 0-0.18.
- Looks: any colours, 0-5 grain stripes; handle sizes beyond the training's.

Every drawn object must stay solvable: `open_world_set` keeps an object only when the privileged
expert opens it in `min_expert_rate` of `expert_trials` trials, and reports the rate of each
candidate and each rejection, so the set's solvable share is a figure, not an assumption.

Names: `world:CATEGORY:SEED` (resolved by `harness.catalogue.get_object`). The seeds of a held-out set
are `1_000_000 + 1000 * set_seed + j`, those of a training set (`training=True`: demonstrations for
BC from the same distribution) `2_000_000 + 1000 * set_seed + j`; both lie far from the catalogue's
(below 1000) and `gen:`'s fresh seeds, so no training object is ever a held-out one.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from harness.objects import CATEGORIES, FIXED_HANDLE, Category, ObjectSpec, Rgba, finish

WORLD_PREFIX = "world:"
SET_SEED_BASE = 1_000_000
TRAINING_SEED_BASE = 2_000_000
# Draws from one set seed: far more than any set needs (2 per category, a few rejected).
CANDIDATES_PER_CATEGORY = 1000


def world_name(category: Category, seed: int) -> str:
    return f"{WORLD_PREFIX}{category}:{seed}"


def parse_world_name(name: str) -> tuple[Category, int]:
    """`world:CATEGORY:SEED` -> (category, seed); `KeyError` naming the form otherwise."""
    parts = name[len(WORLD_PREFIX) :].split(":") if name.startswith(WORLD_PREFIX) else []
    if len(parts) != 2 or parts[0] not in CATEGORIES or not parts[1].isdigit():
        raise KeyError(f"object {name!r}: expected world:CATEGORY:SEED, CATEGORY one of {CATEGORIES}")
    return parts[0], int(parts[1])  # type: ignore[return-value]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _either(rng: np.random.Generator, a: str, b: str) -> str:
    return a if rng.random() < 0.5 else b


def _colour(rng: np.random.Generator, lo: float = 0.05, hi: float = 0.95) -> Rgba:
    r, g, b = (float(v) for v in rng.uniform(lo, hi, 3))
    return (r, g, b, 1.0)


def draw(category: Category, seed: int, *, opens: str | None = None) -> ObjectSpec:
    """One open-world object of `category` from the table above, deterministically from `seed`;
    `opens` forces a hinged door's direction ("push" or "pull")."""
    if category not in CATEGORIES:
        raise ValueError(f"category {category!r}: expected one of {CATEGORIES}")
    rng = np.random.default_rng([0x0BE7, ord(category), seed])
    common = {
        "object_id": world_name(category, seed),
        "category": category,
        "leaf_rgba": _colour(rng),
        "frame_rgba": _colour(rng, 0.3, 1.0),
        "handle_rgba": _colour(rng),
        "wall_rgba": _colour(rng, 0.4, 0.95),
        "stripes": int(rng.integers(0, 6)),
        "hinge_damping": _u(rng, 0.5, 3.0),
    }
    if category in ("A", "B"):
        lever = category == "A"
        spec = ObjectSpec(
            kind="door",
            width=_u(rng, 0.75, 0.95),
            height=2.0,
            thickness=0.04,
            bottom=0.01,
            hinge_side=_either(rng, "left", "right"),  # type: ignore[arg-type]
            opens=opens or _either(rng, "push", "pull"),  # type: ignore[arg-type]
            leaf_mass=_u(rng, 8.0, 25.0),
            hinge_friction=_u(rng, 0.5, 2.5),
            closer_torque=_u(rng, 0.0, 5.0),
            closer_zone=_u(rng, 0.05, 0.4),
            latch_strength=300.0,
            handle_height=_u(rng, 0.85, 1.15),
            handle_inset=_u(rng, 0.055, 0.085),
            handle_length=_u(rng, 0.09, 0.15) if lever else _u(rng, 0.045, 0.075),
            handle_standoff=_u(rng, 0.045, 0.07),
            turn=_either(rng, "cw", "ccw"),  # type: ignore[arg-type]
            lever_points=_either(rng, "left", "right"),  # type: ignore[arg-type]
            unlatch_angle=_u(rng, 0.2, 0.7) if lever else _u(rng, 0.3, 0.9),
            handle_travel=1.3 if lever else 1.5,
            handle_spring=_u(rng, 0.2, 1.0) if lever else _u(rng, 0.1, 0.4),
            success_threshold=0.3,
            **common,  # type: ignore[arg-type]
        )
    elif category == "C":
        fridge = bool(rng.random() < 0.4)
        height = _u(rng, 1.3, 1.8) if fridge else _u(rng, 0.5, 0.9)
        handle_height = _u(rng, 0.9, 1.2) if fridge else _u(rng, 0.45, 1.2)
        # A cabinet's leaf spans its handle: the handle sits 0.1-0.25 m below the leaf's top edge.
        bottom = 0.05 if fridge else max(0.05, handle_height + _u(rng, 0.1, 0.25) - height)
        spec = ObjectSpec(
            kind="fridge" if fridge else "cabinet",
            width=_u(rng, 0.55, 0.75) if fridge else _u(rng, 0.35, 0.6),
            height=height,
            thickness=0.05 if fridge else 0.025,
            bottom=bottom,
            hinge_side=_either(rng, "left", "right"),  # type: ignore[arg-type]
            opens="pull",
            leaf_mass=_u(rng, 4.0, 9.0) if fridge else _u(rng, 1.5, 5.0),
            hinge_friction=_u(rng, 0.3, 1.5),
            closer_torque=_u(rng, 0.0, 5.0),
            closer_zone=_u(rng, 0.05, 0.45),
            latch_strength=0.0,
            handle_height=min(handle_height, bottom + height - 0.08),
            handle_inset=_u(rng, 0.035, 0.07),
            handle_length=_u(rng, 0.1, 0.3),
            handle_standoff=_u(rng, 0.03, 0.055),
            **FIXED_HANDLE,
            success_threshold=0.3,
            **common,  # type: ignore[arg-type]
        )
    else:
        front = _u(rng, 0.12, 0.3)
        spec = ObjectSpec(
            kind="drawer",
            width=_u(rng, 0.35, 0.8),
            height=front,
            thickness=0.02,
            bottom=_u(rng, 0.45, 1.1) - front / 2.0,  # the handle (front centre) at 0.45-1.1 m
            hinge_side="right",
            opens="pull",
            leaf_mass=_u(rng, 1.0, 5.0),
            hinge_friction=_u(rng, 1.0, 5.0),
            closer_torque=_u(rng, 0.0, 10.0),
            closer_zone=_u(rng, 0.0, 0.18),
            latch_strength=0.0,
            handle_height=0.0,  # finish() puts it at the front's centre
            handle_inset=0.0,
            handle_length=_u(rng, 0.08, 0.3),
            handle_standoff=_u(rng, 0.03, 0.055),
            **FIXED_HANDLE,
            success_threshold=0.12,
            **common,  # type: ignore[arg-type]
        )
    return finish(spec)


def world_object(name: str) -> ObjectSpec:
    """The object a `world:CATEGORY:SEED` name stands for."""
    category, seed = parse_world_name(name)
    return draw(category, seed)


@dataclass(frozen=True, kw_only=True)
class Candidate:
    """One drawn object and how the expert did on it."""

    name: str
    opened: int
    trials: int
    trips: int
    accepted: bool
    summary: str  # the object's open-world draws in words (direction, hinge, turn, height)


@dataclass(frozen=True, kw_only=True)
class OpenWorldSet:
    """The objects of one set seed and every candidate the expert was tried on."""

    seed: int
    names: tuple[str, ...]
    candidates: tuple[Candidate, ...] = field(default=())

    @property
    def expert_rate(self) -> tuple[int, int]:
        """(candidates accepted, candidates tried)."""
        return sum(c.accepted for c in self.candidates), len(self.candidates)


def describe(spec: ObjectSpec) -> str:
    """The draws a reader needs to tell the objects apart."""
    parts = [spec.kind]
    if spec.category in ("A", "B", "C"):
        parts += [spec.opens, f"{spec.hinge_side} hinge"]
    if spec.category in ("A", "B"):
        parts.append(f"{spec.turn} {spec.unlatch_angle:.2f} rad")
    if spec.category == "A":
        parts.append(f"lever points {spec.lever_points}")
    parts += [f"handle {spec.handle_height:.2f} m", f"{spec.leaf_mass:.0f} kg"]
    parts.append(f"closer {spec.closer_torque:.1f} over {spec.closer_zone:.2f}")
    return ", ".join(parts)


ExpertCheck = Callable[[str, int], tuple[int, int]]  # (name, trials) -> (opened, trips)


def expert_check(name: str, trials: int) -> tuple[int, int]:
    """The privileged expert's (opened, trips) on `name` over seeds 0 .. trials - 1."""
    from harness.expert import expert_outcome  # noqa: PLC0415 (lazy: pybullet)

    outcomes = [expert_outcome(name, s) for s in range(trials)]
    return sum(o.success for o in outcomes), sum(o.safety_event is not None for o in outcomes)


def open_world_set(
    seed: int,
    *,
    per_category: int = 2,
    expert_trials: int = 10,
    min_expert_rate: float = 0.9,
    training: bool = False,
    check: ExpertCheck = expert_check,
    progress: Callable[[Candidate], None] | None = None,
) -> OpenWorldSet:
    """`per_category` objects of each category for `seed`, each opened by the expert in at least
    `min_expert_rate` of `expert_trials` trials, with at least one push door among them.

    Candidates are drawn in order (category c's j-th has seed `SET_SEED_BASE + 1000 * seed + j`, or
    from `TRAINING_SEED_BASE` for a training set); when no accepted door of A or B pushes, B's last
    place is drawn as a push door.
    """
    if per_category < 1 or expert_trials < 1 or not 0.0 < min_expert_rate <= 1.0:
        raise ValueError("per_category and expert_trials must be >= 1, min_expert_rate in (0, 1]")
    base = (TRAINING_SEED_BASE if training else SET_SEED_BASE) + 1000 * seed
    names: list[str] = []
    tried: list[Candidate] = []
    seen: dict[str, Candidate] = {}  # a candidate is tried once, whichever pass reaches it

    def accept(category: Category, want: int, opens: str | None) -> list[str]:
        kept: list[str] = []
        for j in range(CANDIDATES_PER_CATEGORY):
            spec = draw(category, base + j)
            if opens is not None and spec.opens != opens:
                continue
            candidate = seen.get(spec.object_id)
            if candidate is None:
                opened, trips = check(spec.object_id, expert_trials)
                candidate = Candidate(
                    name=spec.object_id,
                    opened=opened,
                    trials=expert_trials,
                    trips=trips,
                    accepted=opened >= min_expert_rate * expert_trials,
                    summary=describe(spec),
                )
                seen[spec.object_id] = candidate
                tried.append(candidate)
                if progress is not None:
                    progress(candidate)
            if candidate.accepted and spec.object_id not in names:
                kept.append(spec.object_id)
                if len(kept) == want:
                    return kept
        raise RuntimeError(f"open-world set {seed}: fewer than {want} {category} objects the expert opens")

    for category in CATEGORIES:
        if category == "B" and not any(draw(*parse_world_name(n)).opens == "push" for n in names):
            names += accept("B", per_category - 1, None) if per_category > 1 else []
            names += accept("B", 1, "push")
        else:
            names += accept(category, per_category, None)
    return OpenWorldSet(seed=seed, names=tuple(names), candidates=tuple(tried))


def summary_lines(world: OpenWorldSet) -> Sequence[str]:
    accepted, tried = world.expert_rate
    lines = [f"open-world set {world.seed}: {len(world.names)} objects, expert accepted {accepted}/{tried}"]
    for c in world.candidates:
        mark = "kept" if c.name in world.names else ("rejected" if not c.accepted else "spare")
        lines.append(f"  {c.name}: expert {c.opened}/{c.trials}, {c.trips} trips, {mark}: {c.summary}")
    return lines
