"""The `[recorder]` config table: whether trials are recorded, where, and how much disk they may take."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

# "auto": on with the hardware backend (the robot), off in simulation, where the harness can re-run any
# trial from its seed and a bag per practice trial would only fill the disk.
RecordMode = Literal["auto", "on", "off"]

MIB = 1 << 20


@dataclass(frozen=True, kw_only=True)
class RecorderConfig:
    """One bag (ROS 2, MCAP storage) per trial, in `folder` (default `<run dir>/bags`).

    A bag whose file passes `max_bag_bytes` is closed and the trial goes on in a new split (rotation);
    when the folder's bags pass `max_total_bytes`, the oldest finished ones are deleted (the budget).
    A chunk is written out when it holds `chunk_bytes` or is `max_chunk_age_s` old, so a crash loses at
    most that much. Messages wait for the writer thread in a queue of `queue_messages`; past that they
    are dropped and counted, never waited for (a driver's receive thread must not block).
    """

    record: RecordMode = "auto"
    folder: Path | None = None
    max_bag_bytes: int = 1024 * MIB
    max_total_bytes: int = 20 * 1024 * MIB
    chunk_bytes: int = 1 * MIB
    max_chunk_age_s: float = 1.0
    queue_messages: int = 4096
    images: bool = True  # colour and depth of every frame the agent read; off leaves camera info only

    def __post_init__(self) -> None:
        if self.record not in get_args(RecordMode):
            raise ValueError(f"record = {self.record!r}: expected one of {get_args(RecordMode)}")
        if self.chunk_bytes < 1024:
            raise ValueError(f"chunk_bytes = {self.chunk_bytes}: expected >= 1024")
        if self.max_bag_bytes < self.chunk_bytes:
            raise ValueError(
                f"max_bag_bytes = {self.max_bag_bytes}: expected >= chunk_bytes ({self.chunk_bytes})"
            )
        if self.max_total_bytes < self.max_bag_bytes:
            raise ValueError(
                f"max_total_bytes = {self.max_total_bytes}: expected >= max_bag_bytes ({self.max_bag_bytes})"
            )
        if not (math.isfinite(self.max_chunk_age_s) and self.max_chunk_age_s > 0.0):
            raise ValueError(f"max_chunk_age_s = {self.max_chunk_age_s!r}: expected > 0")
        if self.queue_messages < 1:
            raise ValueError(f"queue_messages = {self.queue_messages}: expected >= 1")

    def enabled_for(self, backend: str) -> bool:
        """Whether trials on robot backend `backend` are recorded."""
        return self.record == "on" or (self.record == "auto" and backend == "hardware")
