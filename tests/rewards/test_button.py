"""The reward button: key mapping, the reward window, timeouts and an unplugged device."""

from __future__ import annotations

import errno
import os
import sys
import types
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import pytest

from agent.clock import ManualClock
from agent.rewards import RewardError, RewardRequest
from agent.rewards.button import (
    EV_LED,
    EV_SND,
    SND_BELL,
    ButtonConfig,
    ButtonRewardSource,
    EvdevReader,
    decode_window,
)
from agent.safety import SafetyEvent
from tests.rewards import recorded as rec

pytestmark = pytest.mark.unit

KEY_MAP = ButtonConfig().key_map()
DEADLINE_NS = rec.WINDOW_OPEN_NS + 30_000_000_000


def _request(**kw: Any) -> RewardRequest:
    return RewardRequest(trial_index=3, object_id="door-a1", final_rgb=np.zeros((4, 4, 3), np.uint8), **kw)


def _decode(*streams: Any) -> Any:
    return decode_window(rec.events(*streams), KEY_MAP, opened_ns=rec.WINDOW_OPEN_NS, deadline_ns=DEADLINE_NS)


@pytest.mark.parametrize(
    ("stream", "expected"),
    [(rec.PAGEDOWN_AT_101, 1), (rec.PAGEUP_AT_102, 0), (rec.B_AT_102, -1)],
)
def test_default_key_map_decodes_a_press_in_the_window(stream: Any, expected: int) -> None:
    assert _decode(stream).value == expected


def test_configured_key_map_replaces_the_defaults() -> None:
    config = ButtonConfig(success_keys=("KEY_VOLUMEUP",), failure_keys=("114",), violation_keys=())
    result = decode_window(
        rec.events(rec.PAGEDOWN_AT_101, rec.VOLUMEUP_AT_100_5),
        config.key_map(),
        opened_ns=rec.WINDOW_OPEN_NS,
        deadline_ns=DEADLINE_NS,
    )
    assert (result.value, result.ignored_unmapped) == (1, 0)


def test_presses_stamped_before_the_window_are_ignored() -> None:
    result = _decode(rec.EARLY_PAGEUP, rec.EARLY_PAGEUP_RELEASE, rec.PAGEDOWN_AT_101)
    assert (result.value, result.ignored_early) == (1, 1)


def test_presses_stamped_after_the_deadline_are_ignored() -> None:
    result = _decode(rec.PAGEDOWN_AT_140)
    assert (result.value, result.ignored_late) == (None, 1)


def test_releases_autorepeats_and_unmapped_keys_never_decide() -> None:
    result = _decode(rec.AUTOREPEAT_PAGEDOWN_AT_100_2, rec.VOLUMEUP_AT_100_5, rec.EARLY_PAGEUP_RELEASE)
    assert (result.value, result.ignored_unmapped) == (None, 1)


def test_the_first_mapped_press_wins() -> None:
    assert _decode(rec.PAGEDOWN_AT_101, rec.B_AT_102).value == 1


def test_a_key_mapped_twice_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="mapped to both"):
        ButtonConfig(success_keys=("KEY_B",), violation_keys=("KEY_B",))


def test_an_unknown_key_name_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="KEY_NOPE"):
        ButtonConfig(success_keys=("KEY_NOPE",))


def _source(reader: rec.RecordedReader, clock: ManualClock, window_s: float = 30.0) -> ButtonRewardSource:
    config = ButtonConfig(device="/dev/input/recorded", window_s=window_s)
    return ButtonRewardSource(config, reader=reader, clock=clock).open()


def test_button_source_drains_queued_presses_then_takes_the_press_in_the_window() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, queued=rec.events(rec.B_AT_102), live=rec.events(rec.PAGEDOWN_AT_101))
    with _source(reader, clock) as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.source, outcome.stamp_ns) == (1, "button", 101_250_000_000)


def test_button_source_ignores_a_stale_press_that_arrives_inside_the_window() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, live=rec.events(rec.EARLY_PAGEUP, rec.PAGEDOWN_AT_101))
    with _source(reader, clock) as source:
        assert source.get_reward(_request()).value == 1


def test_button_source_times_out_with_no_reward() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, live=rec.events(rec.PAGEDOWN_AT_140))
    with _source(reader, clock, window_s=5.0) as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.has_reward) == (None, False)
    assert "timeout" in outcome.reason


def test_button_source_cues_the_window_open_then_closed() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, live=rec.events(rec.PAGEUP_AT_102))
    with _source(reader, clock) as source:
        source.get_reward(_request())
    assert reader.cues == [True, False]


def test_unplugged_mid_window_gives_no_reward_even_after_a_late_press() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(
        clock, live=rec.events(rec.PAGEDOWN_AT_101), unplug_at_ns=rec.WINDOW_OPEN_NS + 500_000_000
    )
    with _source(reader, clock) as source:
        outcome = source.get_reward(_request())
    assert outcome.value is None
    assert "disconnected" in outcome.reason


def test_after_an_unplug_the_next_window_reopens_the_device() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, unplug_at_ns=rec.WINDOW_OPEN_NS + 1)
    with _source(reader, clock) as source:
        source.get_reward(_request())
        reader.unplug_at_ns = None
        reader.live = rec.events([(clock.now_ns() // 1_000_000_000 + 1, 0, 1, 104, 1)])
        outcome = source.get_reward(_request())
    assert (reader.opens, outcome.value) == (2, 0)


def test_a_device_that_cannot_be_reopened_gives_no_reward() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, unplug_at_ns=rec.WINDOW_OPEN_NS + 1)
    with _source(reader, clock) as source:
        source.get_reward(_request())
        reader.open_fails = True
        outcome = source.get_reward(_request())
    assert outcome.value is None
    assert "unavailable" in outcome.reason


def test_a_safety_trip_is_minus_one_without_asking_the_operator() -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    reader = rec.RecordedReader(clock, live=rec.events(rec.PAGEDOWN_AT_101))
    trip = SafetyEvent(5, "joint current over threshold", 2, 9.0, 4.0)
    with _source(reader, clock) as source:
        outcome = source.get_reward(_request(safety_events=(trip,)))
    assert (outcome.value, outcome.source, reader.reads) == (-1, "safety", 0)


# The real evdev reader against a stand-in `evdev` module: the same decoding path as on the robot.


class _FakeInputDevice:
    """Just enough of python-evdev's InputDevice: a selectable fd, read(), capabilities, write, LEDs."""

    script: ClassVar[list[Any]] = []
    caps: ClassVar[dict[int, list[int]]] = {EV_SND: [SND_BELL], EV_LED: [0, 1, 2]}
    instances: ClassVar[list[_FakeInputDevice]] = []

    def __init__(self, path: str) -> None:
        self.path = path
        self.name = "Recorded Presenter"
        self._r, self._w = os.pipe()
        os.write(self._w, b"x")  # always readable: read() decides what is there
        self.fd = self._r
        self.written: list[tuple[int, int, int]] = []
        self.leds: list[tuple[int, int]] = []
        self.grabbed = False
        _FakeInputDevice.instances.append(self)

    def grab(self) -> None:
        self.grabbed = True

    def ungrab(self) -> None:
        self.grabbed = False

    def close(self) -> None:
        for fd in (self._r, self._w):
            os.close(fd)

    def capabilities(self) -> dict[int, list[int]]:
        return self.caps

    def write(self, etype: int, code: int, value: int) -> None:
        self.written.append((etype, code, value))

    def syn(self) -> None:
        self.written.append((0, 0, 0))

    def set_led(self, led: int, value: int) -> None:
        self.leds.append((led, value))

    def read(self) -> Iterator[Any]:
        if not self.script:
            raise BlockingIOError(errno.EAGAIN, "no events")
        batch = self.script.pop(0)
        if isinstance(batch, OSError):
            raise batch
        return iter(
            [types.SimpleNamespace(sec=t[0], usec=t[1], type=t[2], code=t[3], value=t[4]) for t in batch]
        )


@pytest.fixture
def fake_evdev(monkeypatch: pytest.MonkeyPatch) -> type[_FakeInputDevice]:
    _FakeInputDevice.instances = []
    monkeypatch.setitem(sys.modules, "evdev", types.SimpleNamespace(InputDevice=_FakeInputDevice))
    return _FakeInputDevice


def _evdev_source(clock: ManualClock) -> ButtonRewardSource:
    # the window's cue alone; the press's acknowledgement (the same LED by default) has its own tests
    config = ButtonConfig(device="/dev/input/event-presenter", window_s=30.0, ack_led="")
    reader = EvdevReader(config, realtime_ns=clock.now_ns)
    return ButtonRewardSource(config, reader=reader, clock=clock)


def test_evdev_reader_decodes_a_recorded_press_and_cues(fake_evdev: type[_FakeInputDevice]) -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [rec.EARLY_PAGEUP, rec.PAGEDOWN_AT_101]  # the first batch is drained
    with _evdev_source(clock).open() as source:
        outcome = source.get_reward(_request())
    device = fake_evdev.instances[0]
    assert (outcome.value, device.written[0], device.leds) == (1, (EV_SND, SND_BELL, 1), [(2, 1), (2, 0)])


def test_evdev_reader_turns_enodev_into_no_reward(fake_evdev: type[_FakeInputDevice]) -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [[], OSError(errno.ENODEV, "No such device")]
    with _evdev_source(clock).open() as source:
        outcome = source.get_reward(_request())
    assert outcome.value is None
    assert "ENODEV" in outcome.reason


def test_evdev_missing_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "evdev", None)
    source = ButtonRewardSource(ButtonConfig(device="/dev/input/event0"))
    with pytest.raises(RewardError, match="optional package 'evdev'"):
        source.open()


def _acked_source(clock: ManualClock, **config: Any) -> ButtonRewardSource:
    cfg = ButtonConfig(device="/dev/input/event-presenter", window_s=30.0, cue_led="", **config)
    reader = EvdevReader(cfg, realtime_ns=clock.now_ns, sleep=lambda _: None)
    return ButtonRewardSource(cfg, reader=reader, clock=clock)


def test_a_registered_press_flashes_the_led_and_says_so(fake_evdev: type[_FakeInputDevice]) -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [[], rec.PAGEDOWN_AT_101]
    with _acked_source(clock, ack_flashes=2).open() as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.acknowledged) == (1, "LED_SCROLLL flashed")
    assert fake_evdev.instances[0].leds == [(2, 1), (2, 0), (2, 1), (2, 0)]


def test_a_device_without_the_led_takes_the_press_unacknowledged(
    fake_evdev: type[_FakeInputDevice], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fake_evdev, "caps", {EV_SND: [SND_BELL]})
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [[], rec.PAGEUP_AT_102]
    with _acked_source(clock).open() as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.acknowledged, fake_evdev.instances[0].leds) == (0, "", [])


def test_an_led_that_fails_never_costs_the_reward(
    fake_evdev: type[_FakeInputDevice], monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(self: _FakeInputDevice, led: int, value: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(fake_evdev, "set_led", broken)
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [[], rec.B_AT_102]
    with _acked_source(clock).open() as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.acknowledged) == (-1, "")


def test_the_acknowledgement_can_be_turned_off(fake_evdev: type[_FakeInputDevice]) -> None:
    clock = ManualClock(rec.WINDOW_OPEN_NS)
    fake_evdev.script = [[], rec.PAGEDOWN_AT_101]
    with _acked_source(clock, ack_led="").open() as source:
        outcome = source.get_reward(_request())
    assert (outcome.value, outcome.acknowledged, fake_evdev.instances[0].leds) == (1, "", [])
