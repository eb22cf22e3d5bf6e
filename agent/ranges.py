"""Physical ranges of config fields: declared once in the field's metadata, checked by one function.

A field written `max_x_m: float = bounded(0.05, 0.0, 0.3, "m", "why")` carries a `Range`;
`check_ranges(self)` in `__post_init__` refuses NaN, inf and anything outside it (each item of a
tuple field), so a file, a flag and a direct construction meet the same ceiling. The ceilings are the
hardware's limits (`../shared/specs/`); `docs/config-ranges.md` is the table generated from them.
Kept out of `agent.config` so that a subsystem's config module can import it without a cycle.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")

RANGE_KEY = "owmm.range"


@dataclass(frozen=True)
class Range:
    """A closed interval [low, high] in `unit` (open at `low` when `low_open`), and why it is so."""

    low: float
    high: float
    unit: str
    why: str
    low_open: bool = False

    def contains(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        return math.isfinite(value) and above and value <= self.high

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]{unit}"


class OutOfRangeError(ValueError):
    """A value outside its field's `Range` (or not finite); `name` is the field, `[i]` for a tuple item."""

    def __init__(self, name: str, value: object, bounds: Range) -> None:
        self.name = name
        self.value = value
        self.range = bounds
        super().__init__(self.message(name))

    def message(self, key: str) -> str:
        """The message with `key` (e.g. the dotted TOML path) in place of the bare field name."""
        return f"{key} = {self.value!r}: expected {self.range.describe()} ({self.range.why})"


def bounded(default: T, low: float, high: float, unit: str, why: str, *, low_open: bool = False) -> T:
    """A dataclass field with `default` whose value must lie in the range (see `Range`)."""
    result: T = field(default=default, metadata={RANGE_KEY: Range(low, high, unit, why, low_open)})
    return result


def positive(default: T, high: float, unit: str, why: str) -> T:
    """`bounded` for a quantity that must be > 0: (0, high]."""
    return bounded(default, 0.0, high, unit, why, low_open=True)


def range_of(config: type[Any] | object, name: str) -> Range:
    """The `Range` of field `name` of a dataclass (class or instance)."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        if f.name == name and RANGE_KEY in f.metadata:
            bounds: Range = f.metadata[RANGE_KEY]
            return bounds
    raise KeyError(f"{name!r} has no range")


def check_ranges(config: object) -> None:
    """Raise `OutOfRangeError` for the first ranged field of dataclass `config` outside its range.

    None (an unset optional value) passes; so does a field without a range."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        bounds = f.metadata.get(RANGE_KEY)
        if bounds is None:
            continue
        value = getattr(config, f.name)
        if value is None:
            continue
        items = enumerate(value) if isinstance(value, tuple) else [(None, value)]
        for i, item in items:
            number = isinstance(item, int | float) and not isinstance(item, bool)
            if not (number and bounds.contains(float(item))):
                raise OutOfRangeError(f.name if i is None else f"{f.name}[{i}]", item, bounds)


def symmetric(bounds: Range) -> Range:
    """[-high, high] of `bounds`: a signed velocity whose magnitude meets a speed limit."""
    return Range(-bounds.high, bounds.high, bounds.unit, bounds.why)


def flag(bounds: Range) -> Callable[[str], float]:
    """An argparse `type=` for a number within `bounds`: a CLI flag meets the config's ceiling."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a number") from err
        if not bounds.contains(value):
            raise argparse.ArgumentTypeError(f"{value!r}: expected {bounds.describe()} ({bounds.why})")
        return value

    return parse
