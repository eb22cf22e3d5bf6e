"""The joint-current safety monitor: a latched trip that stops every moving device.

Low-cost arms have no precise force sensing, so the agent thresholds joint currents (system.md,
Trials). The first sample over its threshold latches a trip, calls every registered stop hook
(arm and base), and makes every later motion command raise `SafetyTripError` until `reset()`.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from typing import NamedTuple

from agent.errors import SafetyTripError

log = logging.getLogger(__name__)


class JointCurrents(NamedTuple):
    """One sample of joint currents in A (or torque-equivalent), with its receive time."""

    stamp_ns: int
    amps: tuple[float, ...]


class SafetyEvent(NamedTuple):
    """Why motion was stopped."""

    stamp_ns: int
    reason: str
    joint: int | None = None
    value_a: float | None = None
    threshold_a: float | None = None


class SafetyMonitor:
    """Per-joint |current| thresholds, latched; thread-safe (fed from a report thread)."""

    def __init__(self, thresholds_a: Sequence[float]) -> None:
        # NaN or inf would compare False for ever: a monitor that can never trip.
        if not thresholds_a or not all(math.isfinite(t) and t > 0.0 for t in thresholds_a):
            raise ValueError(f"current thresholds must be positive and finite, got {list(thresholds_a)}")
        self.thresholds_a = tuple(float(t) for t in thresholds_a)
        self._lock = threading.Lock()
        self._stop_hooks: list[Callable[[], None]] = []
        self._event: SafetyEvent | None = None

    def add_stop_hook(self, hook: Callable[[], None]) -> None:
        """Register a function that stops a device; called once per trip, from the tripping thread."""
        with self._lock:
            self._stop_hooks.append(hook)

    @property
    def event(self) -> SafetyEvent | None:
        """The latched trip, or None while not tripped."""
        return self._event

    @property
    def tripped(self) -> bool:
        return self._event is not None

    def check(self, sample: JointCurrents) -> SafetyEvent | None:
        """Compare one sample with the thresholds; trip on the first joint over its limit."""
        for joint, (amps, limit) in enumerate(zip(sample.amps, self.thresholds_a, strict=False)):
            if abs(amps) > limit:
                return self.trip(
                    SafetyEvent(sample.stamp_ns, "joint current over threshold", joint, amps, limit)
                )
        return None

    def trip(self, event: SafetyEvent) -> SafetyEvent:
        """Latch `event` (the first one wins) and stop every device."""
        with self._lock:
            if self._event is not None:
                return self._event
            self._event = event
            hooks = list(self._stop_hooks)
        if event.joint is None:  # a trip without a current reading (e.g. a controller collision error)
            log.warning("safety trip: %s", event.reason)
        else:
            log.warning(
                "safety trip: %s (joint %s, %s A > %s A)",
                event.reason,
                event.joint,
                event.value_a,
                event.threshold_a,
            )
        for hook in hooks:
            try:
                hook()
            except Exception:  # one device failing to stop must not keep the others moving
                log.exception("stop hook %r failed during a safety trip", hook)
        return event

    def require_clear(self) -> None:
        """Raise `SafetyTripError` while a trip is latched; called in every motion send path."""
        event = self._event
        if event is not None:
            raise SafetyTripError(f"motion refused: safety trip latched ({event.reason})")

    def reset(self) -> None:
        """Clear the latch; only an explicit recovery step calls this."""
        with self._lock:
            self._event = None
