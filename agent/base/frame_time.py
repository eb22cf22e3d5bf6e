"""Receive times of CAN frames: the interface's own stamp (wall clock) mapped onto the driver's `Clock`.

SocketCAN stamps each frame with the kernel's receive time (CLOCK_REALTIME, s since the epoch) and
python-can's virtual bus with `time.time()` at send; a driver reads the frame later, after any backlog.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

# An epoch time in float seconds resolves to about 0.24 us, so a stamp may round a little past "now".
FLOAT_EPOCH_RESOLUTION_NS = 1_000


class StampVerdict(enum.Enum):
    TRUSTED = "trusted"  # 0 <= age <= the plausible bound
    ABSENT = "absent"  # the interface gave no stamp (0.0 or not finite): the read time is used
    FUTURE = "future"  # stamped after it was read (wall clock stepped back, foreign time base)
    TOO_OLD = "too_old"  # older than the plausible bound (a long stall, or a foreign time base)


class FrameTime(NamedTuple):  # a NamedTuple: one is made per frame, and it builds 3x faster
    """When a frame was received: `stamp_ns` on the driver's Clock, `bus_ns` as the interface gave it."""

    stamp_ns: int
    bus_ns: int | None  # the interface's stamp in ns since the epoch; None when it gave none
    age_ns: int  # how long the frame waited before it was read (>= 0)
    verdict: StampVerdict


def frame_time(bus_stamp_s: float, *, read_clock_ns: int, read_wall_ns: int, max_age_ns: int) -> FrameTime:
    """Map a frame's wall-clock bus stamp onto the Clock that read it at `read_clock_ns`.

    The frame's age is measured on the wall clock (`read_wall_ns`, `time.time_ns()` taken just after
    `read_clock_ns`) and subtracted from the Clock's read time. On `WallClock` this is the kernel's
    receive time on the monotonic clock. On a simulated or manual Clock it is the read time less the
    real time the frame waited, i.e. a backlog ages a frame as if that Clock ran at real rate while
    the frame waited. Reading the Clock first means a preemption between the two reads can only make
    the frame look older, never fresher than it is.

    A stamp in the future is clamped to the read time (a frame cannot be received after it was read);
    a stamp older than `max_age_ns` keeps its claimed age, so it only ever looks stale. Both come back
    with their verdict for the caller to count.
    """
    if not math.isfinite(bus_stamp_s) or bus_stamp_s <= 0.0:
        return FrameTime(stamp_ns=read_clock_ns, bus_ns=None, age_ns=0, verdict=StampVerdict.ABSENT)
    bus_ns = round(bus_stamp_s * 1e9)
    age_ns = read_wall_ns - bus_ns  # age = t_read - t_bus, both on the wall clock
    if age_ns < -FLOAT_EPOCH_RESOLUTION_NS:
        verdict = StampVerdict.FUTURE
    elif age_ns > max_age_ns:
        verdict = StampVerdict.TOO_OLD
    else:
        verdict = StampVerdict.TRUSTED
    age_ns = max(0, age_ns)
    # t_frame = t_read(Clock) - age
    return FrameTime(stamp_ns=read_clock_ns - age_ns, bus_ns=bus_ns, age_ns=age_ns, verdict=verdict)


__all__ = ["FLOAT_EPOCH_RESOLUTION_NS", "FrameTime", "StampVerdict", "frame_time"]
