"""Derive per-joint current thresholds from recorded current logs: max |I| of nominal motion x margin.

Logs are CSV with a header `stamp_ns,j1,...,j6` (what `owmm arm record-currents` writes). Usage:
`python -m calibration.currents LOG.csv [...] --margin 1.5 --floor-a 0.5 --out THRESHOLDS.toml`
"""

from __future__ import annotations

import argparse
import csv
import datetime
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from agent.arm.thresholds import DEFAULT_PATH, SCHEMA_VERSION, CurrentThresholds, thresholds_toml
from agent.errors import DataError
from agent.storage import atomic_write_bytes

JOINTS = 6
HEADER = ["stamp_ns", *(f"j{i}" for i in range(1, JOINTS + 1))]


def read_log(path: Path) -> list[tuple[float, ...]]:
    """All samples of one log; `DataError` naming the line on a bad header or value."""
    with path.open(newline="") as f:
        rows = csv.reader(f)
        header = next(rows, None)
        if header != HEADER:
            raise DataError(f"{path}: header {header!r}, expected {HEADER!r}")
        samples = []
        for line_no, row in enumerate(rows, start=2):
            try:
                values = tuple(float(v) for v in row[1 : JOINTS + 1])
            except ValueError as err:
                raise DataError(f"{path}:{line_no}: {err}") from err
            if len(values) != JOINTS or not all(math.isfinite(v) for v in values):
                raise DataError(f"{path}:{line_no}: expected {JOINTS} finite currents, got {row!r}")
            samples.append(values)
    if not samples:
        raise DataError(f"{path}: no samples")
    return samples


def derive_thresholds(samples: Iterable[Sequence[float]], margin: float, floor_a: float) -> tuple[float, ...]:
    """threshold_j = max(floor, margin * max_t |I_j(t)|)."""
    peak = [0.0] * JOINTS
    for sample in samples:
        for j in range(JOINTS):
            peak[j] = max(peak[j], abs(sample[j]))
    return tuple(max(floor_a, margin * p) for p in peak)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m calibration.currents", description=__doc__)
    parser.add_argument("logs", nargs="+", type=Path)
    parser.add_argument("--margin", type=float, default=1.5)
    parser.add_argument("--floor-a", type=float, default=0.5, help="lowest threshold, A (idle joints)")
    parser.add_argument("--arm", default="xarm6")
    parser.add_argument("--source", default="", help="what the logs recorded (arm, motion, payload)")
    parser.add_argument("--out", type=Path, default=DEFAULT_PATH)
    args = parser.parse_args(argv)
    samples = [s for path in args.logs for s in read_log(path)]
    thresholds = CurrentThresholds(
        schema_version=SCHEMA_VERSION,
        arm=args.arm,
        thresholds_a=derive_thresholds(samples, args.margin, args.floor_a),
        margin=args.margin,
        source=args.source or ", ".join(p.name for p in args.logs),
        recorded=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    )
    comment = (
        "Per-joint |current| trip thresholds for the joint-current safety monitor (agent/safety.py).\n"
        f"Derived by calibration/currents.py from {len(samples)} samples: "
        f"max |I| x margin, floor {args.floor_a} A.\n"
        "Edit by re-running the tool on new logs; the loader is agent/arm/thresholds.py."
    )
    atomic_write_bytes(args.out, thresholds_toml(thresholds, comment).encode())
    print(f"wrote {args.out}: {', '.join(f'{t:.2f}' for t in thresholds.thresholds_a)} A")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
