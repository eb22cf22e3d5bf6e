"""Recorded T265 sample streams: a JSON-lines file format, a writer, and a replaying `PoseSource`.

One sample per line: `{"stamp_ns": int, "x": m, "y": m, "yaw": rad, "confidence": 0..3}` plus
optional `"vx"`, `"vy"`, `"wz"` (all three or none). Replay maps the first stamp to the clock's time
at `open()`, so a recording plays in simulated or wall time alike.
"""

from __future__ import annotations

import bisect
import json
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from agent.clock import Clock
from agent.errors import DataError, DeviceTimeoutError, StaleDataError
from agent.odometry.interface import PoseSource, VisualOdometrySample
from agent.storage import atomic_write_with
from agent.types import BodyTwist, Pose2D


def sample_to_json(sample: VisualOdometrySample) -> str:
    record: dict[str, Any] = {
        "stamp_ns": sample.stamp_ns,
        "x": sample.pose.x,
        "y": sample.pose.y,
        "yaw": sample.pose.yaw,
        "confidence": sample.confidence,
    }
    if sample.twist is not None:
        record.update(vx=sample.twist.vx, vy=sample.twist.vy, wz=sample.twist.wz)
    return json.dumps(record)


def sample_from_json(line: str) -> VisualOdometrySample:
    """Decode one line; `DataError` naming what is wrong."""
    try:
        record = json.loads(line)
        stamp_ns = record["stamp_ns"]
        confidence = record["confidence"]
        if not isinstance(stamp_ns, int) or not isinstance(confidence, int) or not 0 <= confidence <= 3:
            raise DataError(f"bad stamp_ns or confidence in {line!r}")
        pose = Pose2D(float(record["x"]), float(record["y"]), float(record["yaw"]))
        twist_keys = {"vx", "vy", "wz"} & record.keys()
        if twist_keys and len(twist_keys) != 3:
            raise DataError(f"twist needs vx, vy and wz together in {line!r}")
        twist = (
            BodyTwist(float(record["vx"]), float(record["vy"]), float(record["wz"])) if twist_keys else None
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        if isinstance(err, DataError):
            raise
        raise DataError(f"malformed VO sample line {line!r}: {err}") from err
    return VisualOdometrySample(stamp_ns, pose, twist, confidence)


def write_samples(path: Path, samples: Iterable[VisualOdometrySample]) -> None:
    """Write a recording atomically (a reader never sees half a file)."""

    def write(f: IO[bytes]) -> None:
        for sample in samples:
            f.write((sample_to_json(sample) + "\n").encode())

    atomic_write_with(path, write)


def read_samples(path: Path) -> list[VisualOdometrySample]:
    """Read a recording; `DataError` names the line that does not decode or goes back in time."""
    try:
        lines = path.read_text().splitlines()
    except OSError as err:
        raise DataError(f"cannot read VO recording {path}: {err}") from err
    samples: list[VisualOdometrySample] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            sample = sample_from_json(line)
        except DataError as err:
            raise DataError(f"{path}:{number}: {err}") from err
        if samples and sample.stamp_ns <= samples[-1].stamp_ns:
            raise DataError(f"{path}:{number}: stamp_ns does not increase")
        samples.append(sample)
    return samples


class RecordingPoseSource(PoseSource):
    """Wraps a live source and records every new sample it hands out; written to `path` on close."""

    def __init__(self, inner: PoseSource, path: Path) -> None:
        self.inner = inner
        self.path = path
        self.samples: list[VisualOdometrySample] = []

    def _open(self) -> None:
        self.inner.open()

    def _close(self) -> None:
        try:
            write_samples(self.path, self.samples)
        finally:
            self.inner.close()

    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        self._require_open()
        sample = self.inner.latest(max_age_s)
        if not self.samples or sample.stamp_ns > self.samples[-1].stamp_ns:
            self.samples.append(sample)
        return sample


class ReplayPoseSource(PoseSource):
    """Plays a recording against `clock`: `latest()` is the newest sample due by now (re-stamped)."""

    def __init__(self, path: Path, clock: Clock) -> None:
        self.path = path
        self.clock = clock
        self._samples: list[VisualOdometrySample] = []
        self._stamps: list[int] = []
        self._offset_ns = 0

    def _open(self) -> None:
        self._samples = read_samples(self.path)
        self._stamps = [s.stamp_ns for s in self._samples]
        if self._samples:
            self._offset_ns = self.clock.now_ns() - self._stamps[0]

    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        self._require_open()
        now_ns = self.clock.now_ns()
        index = bisect.bisect_right(self._stamps, now_ns - self._offset_ns) - 1
        if index < 0:
            raise DeviceTimeoutError(f"no sample of {self.path} is due yet")
        sample = self._samples[index]
        sample = sample._replace(stamp_ns=sample.stamp_ns + self._offset_ns)
        if max_age_s is not None and (now_ns - sample.stamp_ns) * 1e-9 > max_age_s:
            raise StaleDataError(f"newest replayed sample is older than {max_age_s} s")
        return sample
