"""`frame_time`: a frame's wall-clock bus stamp mapped onto the driver's Clock, implausible stamps flagged."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.base.frame_time import FLOAT_EPOCH_RESOLUTION_NS, StampVerdict, frame_time

pytestmark = pytest.mark.unit

WALL_NS = 1_765_000_000_000_000_000  # a wall-clock read time, ns since the epoch
CLOCK_NS = 42_000_000_000  # the Clock's read time (monotonic: any origin)
MAX_AGE_NS = 5_000_000_000


def _at(age_s: float) -> float:
    """A bus stamp `age_s` before the wall-clock read time, in float seconds as python-can gives it."""
    return (WALL_NS - round(age_s * 1e9)) * 1e-9


def test_a_frame_that_waited_is_stamped_that_long_before_the_clock_read() -> None:
    when = frame_time(_at(0.3), read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.verdict is StampVerdict.TRUSTED
    assert when.stamp_ns == pytest.approx(CLOCK_NS - 300_000_000, abs=1_000)  # float-second stamp
    assert when.age_ns == pytest.approx(300_000_000, abs=1_000)


def test_on_the_real_clocks_the_stamp_is_the_bus_time_on_the_monotonic_clock() -> None:
    sent_wall_s, sent_monotonic_ns = time.time(), time.monotonic_ns()
    when = frame_time(
        sent_wall_s, read_clock_ns=time.monotonic_ns(), read_wall_ns=time.time_ns(), max_age_ns=MAX_AGE_NS
    )
    # Off only by the time between the two reads of each pair (us; generous for a loaded machine).
    assert when.stamp_ns == pytest.approx(sent_monotonic_ns, abs=50_000_000)


def test_the_bus_stamp_is_kept_in_ns_for_odometry_differences() -> None:
    when = frame_time(_at(0.1), read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.bus_ns == pytest.approx(WALL_NS - 100_000_000, abs=1_000)


def test_a_stamp_in_the_future_is_counted_and_clamped_to_the_read_time() -> None:
    when = frame_time(_at(-2.0), read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.verdict is StampVerdict.FUTURE
    assert (when.stamp_ns, when.age_ns) == (CLOCK_NS, 0)


def test_a_stamp_past_now_by_less_than_the_float_resolution_is_trusted() -> None:
    bus_s = (WALL_NS + FLOAT_EPOCH_RESOLUTION_NS // 2) * 1e-9
    when = frame_time(bus_s, read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.verdict is StampVerdict.TRUSTED
    assert when.stamp_ns == CLOCK_NS


def test_an_absurdly_old_stamp_is_counted_and_keeps_its_age() -> None:
    when = frame_time(_at(3600.0), read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.verdict is StampVerdict.TOO_OLD
    assert when.stamp_ns == pytest.approx(CLOCK_NS - 3600 * 10**9, abs=1_000)  # it only looks stale


@pytest.mark.parametrize("bus_s", [0.0, -1.0, math.nan, math.inf], ids=["zero", "negative", "nan", "inf"])
def test_no_bus_stamp_gives_the_read_time(bus_s: float) -> None:
    when = frame_time(bus_s, read_clock_ns=CLOCK_NS, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.verdict is StampVerdict.ABSENT
    assert (when.stamp_ns, when.bus_ns) == (CLOCK_NS, None)


@settings(deadline=None, derandomize=True)
@given(
    age_s=st.floats(-1e6, 1e6, allow_nan=False),
    read_clock_ns=st.integers(0, 2**62),
)
def test_a_frame_is_never_stamped_after_it_was_read(age_s: float, read_clock_ns: int) -> None:
    when = frame_time(_at(age_s), read_clock_ns=read_clock_ns, read_wall_ns=WALL_NS, max_age_ns=MAX_AGE_NS)
    assert when.stamp_ns <= read_clock_ns
    assert when.stamp_ns == read_clock_ns - when.age_ns
