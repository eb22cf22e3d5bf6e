"""A recorded event stream from a USB presenter, as (sec, usec, type, code, value) tuples, and a reader
that replays it in a simulated timeline (tests only)."""

from __future__ import annotations

from collections.abc import Sequence

from agent.clock import ManualClock
from agent.errors import DeviceConnectionError
from agent.rewards.button import EventReader, InputEvent

# A presenter's page-down press as the kernel reports it: MSC_SCAN, KEY_PAGEDOWN down, SYN, then up.
# Window in the tests opens at t = 100.000000 s.
EARLY_PAGEUP = [(99, 500000, 4, 4, 0x7004B), (99, 500000, 1, 104, 1), (99, 500000, 0, 0, 0)]
EARLY_PAGEUP_RELEASE = [(99, 600000, 4, 4, 0x7004B), (99, 600000, 1, 104, 0), (99, 600000, 0, 0, 0)]
PAGEDOWN_AT_101 = [
    (101, 250000, 4, 4, 0x7004E),
    (101, 250000, 1, 109, 1),
    (101, 250000, 0, 0, 0),
    (101, 380000, 4, 4, 0x7004E),
    (101, 380000, 1, 109, 0),
    (101, 380000, 0, 0, 0),
]
VOLUMEUP_AT_100_5 = [(100, 500000, 1, 115, 1), (100, 500000, 0, 0, 0), (100, 600000, 1, 115, 0)]
PAGEUP_AT_102 = [(102, 0, 1, 104, 1), (102, 0, 0, 0, 0), (102, 90000, 1, 104, 0)]
B_AT_102 = [(102, 0, 1, 48, 1), (102, 0, 0, 0, 0), (102, 90000, 1, 48, 0)]
PAGEDOWN_AT_140 = [(140, 0, 1, 109, 1), (140, 0, 0, 0, 0)]
AUTOREPEAT_PAGEDOWN_AT_100_2 = [(100, 200000, 1, 109, 2)]

WINDOW_OPEN_NS = 100_000_000_000


def events(*streams: Sequence[tuple[int, int, int, int, int]]) -> list[InputEvent]:
    return sorted((InputEvent(*t) for s in streams for t in s), key=lambda e: e.stamp_ns)


class RecordedReader(EventReader):
    """Replays `queued` (already waiting when the window opens) and `live` (arriving later) events.

    Time is the recording's: the reader's clock starts at the window opening and advances as `read`
    waits, so a timeout takes no real time. `unplug_at_ns` makes `read` fail as an unplugged device does.
    """

    def __init__(
        self,
        clock: ManualClock,
        *,
        queued: Sequence[InputEvent] = (),
        live: Sequence[InputEvent] = (),
        unplug_at_ns: int | None = None,
        open_fails: bool = False,
    ) -> None:
        self.clock = clock
        self.queued = list(queued)
        self.live = list(live)
        self.unplug_at_ns = unplug_at_ns
        self.open_fails = open_fails
        self.cues: list[bool] = []
        self.reads = 0
        self.opens = 0

    def _open(self) -> None:
        self.opens += 1
        if self.open_fails:
            raise DeviceConnectionError("recorded device: no such device")

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def drain(self) -> int:
        drained, self.queued = len(self.queued), []
        return drained

    def read(self, timeout_s: float) -> list[InputEvent]:
        self.reads += 1
        until = self.clock.now_ns() + round(timeout_s * 1e9)
        if self.unplug_at_ns is not None and self.unplug_at_ns <= until:
            self.clock.advance(max(0, self.unplug_at_ns - self.clock.now_ns()) * 1e-9)
            raise DeviceConnectionError("recorded device: unplugged (ENODEV)")
        arrived = [e for e in self.live if e.stamp_ns <= until]
        self.live = self.live[len(arrived) :]
        self.clock.advance((until - self.clock.now_ns()) * 1e-9)
        return arrived

    def cue(self, on: bool) -> None:
        self.cues.append(on)
