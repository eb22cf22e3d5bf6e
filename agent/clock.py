"""Time sources: wall time on the robot, simulated time in experiments.

Everything that waits (primitives holding a velocity, controllers, timeouts in loops) asks a `Clock`,
so the same agent code runs in real time on the robot and faster than real time in the harness.
Timestamps are integer nanoseconds.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """A monotonic time source that can also wait."""

    @abstractmethod
    def now_ns(self) -> int:
        """Monotonic time in integer nanoseconds."""

    @abstractmethod
    def sleep(self, seconds: float) -> None:
        """Wait `seconds`; a simulated clock advances the world by that much instead."""

    def now_s(self) -> float:
        return self.now_ns() * 1e-9


class WallClock(Clock):
    """The robot's clock: `time.monotonic_ns` and a real sleep."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            time.sleep(seconds)


class ManualClock(Clock):
    """A clock that moves only when told; for unit tests of code that reads time."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = start_ns

    def now_ns(self) -> int:
        return self._now_ns

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        if seconds < 0.0:
            raise ValueError(f"cannot move a clock backwards by {seconds} s")
        self._now_ns += round(seconds * 1e9)
