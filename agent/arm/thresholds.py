"""Per-joint current thresholds for the safety monitor, stored in `calibration/current_thresholds.toml`.

The file is versioned (`schema_version`) and human-readable; `calibration/currents.py` derives it
from recorded current logs (max |I| of nominal motion times a margin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from agent.config.loader import from_mapping, load_toml
from agent.errors import ConfigError

SCHEMA_VERSION = 1
DEFAULT_PATH = Path(__file__).resolve().parents[2] / "calibration" / "current_thresholds.toml"


@dataclass(frozen=True, kw_only=True)
class CurrentThresholds:
    """|I| limits in A, one per arm joint (base to wrist), and where they came from."""

    schema_version: int
    arm: str
    thresholds_a: tuple[float, ...]
    margin: float
    source: str
    recorded: str = ""

    def __post_init__(self) -> None:
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(
                f"schema_version = {self.schema_version}: this agent reads version {SCHEMA_VERSION}"
            )
        if len(self.thresholds_a) != 6:
            raise ValueError(f"thresholds_a has {len(self.thresholds_a)} values: expected 6 (xArm 6 joints)")
        for joint, value in enumerate(self.thresholds_a, start=1):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(
                    f"thresholds_a[{joint - 1}] (joint {joint}) = {value!r}: expected a positive number"
                )
        if not (math.isfinite(self.margin) and self.margin >= 1.0):
            raise ValueError(f"margin = {self.margin!r}: expected a number >= 1")

    @property
    def is_placeholder(self) -> bool:
        """True for thresholds not measured on a real arm (their `source` says "PLACEHOLDER")."""
        return self.source.strip().upper().startswith("PLACEHOLDER")


def load_thresholds(path: Path = DEFAULT_PATH) -> CurrentThresholds:
    """Read and validate a thresholds file; `ConfigError` naming the key on any problem."""
    data = load_toml(path)
    try:
        return from_mapping(CurrentThresholds, data)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from err


def thresholds_toml(thresholds: CurrentThresholds, comment: str = "") -> str:
    """The file text for `thresholds` (what `calibration/currents.py` writes)."""
    lines = [f"# {line}".rstrip() for line in comment.splitlines()] if comment else []
    values = ", ".join(f"{v:.3f}" for v in thresholds.thresholds_a)
    lines += [
        f"schema_version = {thresholds.schema_version}",
        f'arm = "{thresholds.arm}"',
        f"thresholds_a = [{values}]  # joints 1..6, |I| in A",
        f"margin = {thresholds.margin}",
        f'source = "{thresholds.source}"',
        f'recorded = "{thresholds.recorded}"',
    ]
    return "\n".join(lines) + "\n"
