"""The handheld reward button: an evdev key device (presenter, keypad) read during a reward window.

Two layers: `RewardWindowDecoder` is pure (input events -> a reward or nothing), and `EventReader` is
the device (`EvdevReader` on the robot, recorded streams in tests); `ButtonRewardSource` drives the
reader through the decoder, so tests exercise the same decoding path without `/dev/uinput`.
`evdev` is an optional dependency, imported only when a real device is opened.
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import math
import time
from abc import abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

from agent.clock import Clock, WallClock
from agent.errors import DeviceConnectionError, DeviceError
from agent.lifecycle import Lifecycle
from agent.rewards.interface import RewardError, RewardOutcome, RewardQuestion, RewardRequest, RewardSource

log = logging.getLogger(__name__)

EV_KEY: Final = 0x01
EV_LED: Final = 0x11
EV_SND: Final = 0x12
KEY_PRESS: Final = 1  # value of an EV_KEY event: 0 release, 1 press, 2 autorepeat
SND_BELL: Final = 0x01
SND_TONE: Final = 0x02

# Linux input-event-codes.h, the keys presenters and keypads send; any other key by its number.
KEY_CODES: Final[Mapping[str, int]] = {
    "KEY_ESC": 1,
    "KEY_1": 2,
    "KEY_2": 3,
    "KEY_3": 4,
    "KEY_0": 11,
    "KEY_MINUS": 12,
    "KEY_EQUAL": 13,
    "KEY_ENTER": 28,
    "KEY_B": 48,
    "KEY_DOT": 52,
    "KEY_SPACE": 57,
    "KEY_F5": 63,
    "KEY_KP1": 79,
    "KEY_KP2": 80,
    "KEY_KP3": 81,
    "KEY_KP0": 82,
    "KEY_KPENTER": 96,
    "KEY_UP": 103,
    "KEY_PAGEUP": 104,
    "KEY_LEFT": 105,
    "KEY_RIGHT": 106,
    "KEY_DOWN": 108,
    "KEY_PAGEDOWN": 109,
    "KEY_VOLUMEDOWN": 114,
    "KEY_VOLUMEUP": 115,
    "KEY_PLAYPAUSE": 164,
}
LED_CODES: Final[Mapping[str, int]] = {"LED_NUML": 0, "LED_CAPSL": 1, "LED_SCROLLL": 2}


def key_code(name: str) -> int:
    """The evdev code of a key given by name (`KEY_PAGEDOWN`) or by its decimal number (`"109"`)."""
    if name in KEY_CODES:
        return KEY_CODES[name]
    if name.isdigit():
        return int(name)
    raise ValueError(f"key {name!r}: expected one of {sorted(KEY_CODES)} or a decimal key code")


class InputEvent(NamedTuple):
    """One evdev input event as the kernel stamps it (`struct input_event`)."""

    sec: int
    usec: int
    type: int
    code: int
    value: int

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.usec * 1_000


@dataclass(frozen=True, kw_only=True)
class ButtonConfig:
    """Which device, which keys mean what, and how long the operator has to answer.

    Defaults suit a common USB presenter (page down = opened, page up = failed, `B` = unsafe).
    `device` is an event node, e.g. `/dev/input/by-id/usb-...-event-kbd`.
    """

    device: str = ""
    success_keys: tuple[str, ...] = ("KEY_PAGEDOWN", "KEY_RIGHT", "KEY_KP1")
    failure_keys: tuple[str, ...] = ("KEY_PAGEUP", "KEY_LEFT", "KEY_KP0")
    violation_keys: tuple[str, ...] = ("KEY_B", "KEY_DOT", "KEY_ESC")
    window_s: float = 30.0
    grab: bool = True  # exclusive access, so presses do not also reach a desktop
    cue_sound: bool = True
    cue_led: str = "LED_SCROLLL"  # "" for none
    # A press that decided the answer is acknowledged by flashing this LED `ack_flashes` times, each
    # `ack_flash_s` on and off, where the device reports it (EV_LED); "" for none. Whether the real
    # presenter has an LED it lets the host set is UNCONFIRMED (docs/unconfirmed.md).
    ack_led: str = "LED_SCROLLL"
    ack_flashes: int = 2
    ack_flash_s: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.window_s) and self.window_s > 0.0):
            raise ValueError(f"window_s = {self.window_s!r}: expected a positive number of seconds")
        for name in ("cue_led", "ack_led"):
            led = getattr(self, name)
            if led and led not in LED_CODES:
                raise ValueError(f"{name} = {led!r}: expected one of {sorted(LED_CODES)} or ''")
        if not 1 <= self.ack_flashes <= 10:
            raise ValueError(f"ack_flashes = {self.ack_flashes!r}: expected 1 to 10")
        if not (math.isfinite(self.ack_flash_s) and 0.0 < self.ack_flash_s <= 1.0):
            raise ValueError(f"ack_flash_s = {self.ack_flash_s!r}: expected a duration in (0, 1] s")
        self.key_map()  # raises for unknown or doubly mapped keys

    def key_map(self) -> dict[int, int]:
        """Key code -> reward value."""
        mapping: dict[int, int] = {}
        for names, value in ((self.success_keys, 1), (self.failure_keys, 0), (self.violation_keys, -1)):
            for name in names:
                code = key_code(name)
                if code in mapping:
                    raise ValueError(f"key {name!r} is mapped to both {mapping[code]:+d} and {value:+d}")
                mapping[code] = value
        if not mapping:
            raise ValueError("the button key map is empty: name at least one key")
        return mapping


class WindowResult(NamedTuple):
    """What a reward window produced: the value and the deciding event, or neither."""

    value: int | None
    event: InputEvent | None
    ignored_early: int  # presses stamped before the window opened
    ignored_late: int  # presses stamped after the deadline
    ignored_unmapped: int


class RewardWindowDecoder:
    """Pure decoding of one reward window: the first mapped key press stamped inside
    [opened_ns, deadline_ns] decides; releases, autorepeats and other event types never do."""

    def __init__(self, key_map: Mapping[int, int], *, opened_ns: int, deadline_ns: int) -> None:
        if deadline_ns <= opened_ns:
            raise ValueError(f"reward window [{opened_ns}, {deadline_ns}] ns is empty")
        self.key_map = dict(key_map)
        self.opened_ns = opened_ns
        self.deadline_ns = deadline_ns
        self._decided: InputEvent | None = None
        self._early = self._late = self._unmapped = 0

    def feed(self, event: InputEvent) -> int | None:
        """Take one event; return the reward once decided (and keep returning it)."""
        if self._decided is not None:
            return self.key_map[self._decided.code]
        if event.type != EV_KEY or event.value != KEY_PRESS:
            return None
        stamp = event.stamp_ns
        if stamp < self.opened_ns:
            self._early += 1
            return None
        if stamp > self.deadline_ns:
            self._late += 1
            return None
        if event.code not in self.key_map:
            self._unmapped += 1
            log.debug("reward window: unmapped key %d ignored", event.code)
            return None
        self._decided = event
        return self.key_map[event.code]

    def result(self) -> WindowResult:
        value = None if self._decided is None else self.key_map[self._decided.code]
        return WindowResult(value, self._decided, self._early, self._late, self._unmapped)


def decode_window(
    events: Iterable[InputEvent], key_map: Mapping[int, int], *, opened_ns: int, deadline_ns: int
) -> WindowResult:
    """Decode a finished stream of events for one window (the recorded-stream path)."""
    decoder = RewardWindowDecoder(key_map, opened_ns=opened_ns, deadline_ns=deadline_ns)
    for event in events:
        if decoder.feed(event) is not None:
            break
    return decoder.result()


class EventReader(Lifecycle):
    """An input device the button source reads; raises `DeviceConnectionError` when it goes away."""

    @abstractmethod
    def now_ns(self) -> int:
        """The current time in the clock that stamps this device's events."""

    @abstractmethod
    def drain(self) -> int:
        """Discard every event already queued (presses from before the window); return how many."""

    @abstractmethod
    def read(self, timeout_s: float) -> list[InputEvent]:
        """Events that arrive within `timeout_s` (possibly none)."""

    def cue(self, on: bool) -> None:
        """Show or sound that the window is open (`on`) or closed, where the device can; default none."""

    def acknowledge(self, value: int) -> str:
        """Show the operator that the press which gave `value` was taken, where the device can; say
        how ("" for not at all, the default). Must not raise for the device's own trouble."""
        return ""


# What the operator is asked, by `RewardRequest.question`; the keys keep their meaning (+1 yes, 0 no).
_PROMPTS: dict[RewardQuestion, str] = {
    "opened": "REWARD for trial %d (%s): press success / failure / unsafe within %.0f s",
    "closed": "CLOSED? after trial %d (%s): press success if it is closed, failure if not, within %.0f s",
    "close_by_hand": "CLOSE after trial %d: close %s by hand, then press any reward key within %.0f s",
}


class ButtonRewardSource(RewardSource):
    """The operator's reward: prompt, open a window, decode the first mapped press, or time out."""

    name = "button"

    def __init__(
        self, config: ButtonConfig, *, reader: EventReader | None = None, clock: Clock | None = None
    ) -> None:
        self.config = config
        self.key_map = config.key_map()
        self._reader = reader
        self._clock = clock or WallClock()  # the window is operator time, never simulated time

    def _open(self) -> None:
        if self._reader is None:
            self._reader = EvdevReader(self.config)
        self._open_reader()

    def _open_reader(self) -> None:
        assert self._reader is not None
        try:
            self._reader.open()
        except DeviceError as err:
            raise RewardError(f"reward button {self.config.device!r}: {err}") from err

    def _close(self) -> None:
        if self._reader is not None:
            self._reader.close()

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        reader = self._reader
        assert reader is not None
        if not reader.is_open:  # unplugged in an earlier window: try once to get it back
            try:
                reader.open()
            except DeviceError as err:
                return self._none(f"device unavailable: {err}")
        try:
            drained = reader.drain()
            opened_ns = reader.now_ns()
            deadline_ns = opened_ns + round(self.config.window_s * 1e9)
            decoder = RewardWindowDecoder(self.key_map, opened_ns=opened_ns, deadline_ns=deadline_ns)
            log.info(_PROMPTS[request.question], request.trial_index, request.object_id, self.config.window_s)
            if drained:
                log.debug("reward window: %d queued events from before the window discarded", drained)
            reader.cue(True)
            give_up = self._clock.now_ns() + round(self.config.window_s * 1e9)
            value: int | None = None
            while value is None:
                left_s = (give_up - self._clock.now_ns()) * 1e-9
                if left_s <= 0.0:
                    break
                for event in reader.read(min(left_s, 0.25)):
                    value = decoder.feed(event)
                    if value is not None:
                        break
            reader.cue(False)
        except DeviceConnectionError as err:
            reader.close()
            return self._none(f"device disconnected during the reward window: {err}")
        result = decoder.result()
        if result.value is None:
            return self._none(f"no mapped key pressed within {self.config.window_s:g} s (timeout)")
        assert result.event is not None
        outcome = RewardOutcome(
            value=result.value,
            source=self.name,
            reason=f"key {result.event.code} pressed",
            stamp_ns=result.event.stamp_ns,
        )
        return dataclasses.replace(outcome, acknowledged=self._acknowledge(reader, result.value))

    def _acknowledge(self, reader: EventReader, value: int) -> str:
        """The press is taken whatever the acknowledgement does: any failure of it is only logged."""
        try:
            return reader.acknowledge(value)
        except Exception as err:
            log.warning("reward button: the press acknowledgement failed: %s", err)
            return ""

    def _none(self, reason: str) -> RewardOutcome:
        return RewardOutcome(value=None, source=self.name, reason=reason)


class EvdevReader(EventReader):
    """A real `/dev/input/event*` node through python-evdev (optional dependency `evdev`)."""

    def __init__(
        self,
        config: ButtonConfig,
        *,
        realtime_ns: Callable[[], int] = time.time_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not config.device:
            raise RewardError("reward.button.device is empty: name the input event node of the button")
        self.config = config
        self._realtime_ns = realtime_ns  # evdev stamps events with CLOCK_REALTIME by default
        self._sleep = sleep  # the acknowledgement's flashes are operator time, never simulated time
        self._device: Any = None
        self._evdev: Any = None

    def _open(self) -> None:
        try:
            import evdev  # noqa: PLC0415  (optional dependency, only on the robot)
        except ImportError as err:
            raise RewardError(
                "the reward button needs the optional package 'evdev' (pip install 'owmm[robot]')"
            ) from err
        self._evdev = evdev
        try:
            device = evdev.InputDevice(self.config.device)
        except OSError as err:
            raise DeviceConnectionError(f"cannot open {self.config.device}: {err}") from err
        if self.config.grab:
            try:
                device.grab()
            except OSError as err:
                device.close()
                raise DeviceConnectionError(f"cannot grab {self.config.device}: {err}") from err
        self._device = device
        log.info("reward button open: %s (%s)", self.config.device, getattr(device, "name", "?"))

    def _close(self) -> None:
        device, self._device = self._device, None
        if device is None:
            return
        try:
            if self.config.grab:
                device.ungrab()
        except OSError:
            pass  # already gone
        try:
            device.close()
        except OSError:
            log.debug("closing %s failed", self.config.device, exc_info=True)

    def now_ns(self) -> int:
        return self._realtime_ns()

    def drain(self) -> int:
        return len(self._read_nowait())

    def read(self, timeout_s: float) -> list[InputEvent]:
        import select  # noqa: PLC0415

        self._require_open()
        try:
            ready, _, _ = select.select([self._device.fd], [], [], max(timeout_s, 0.0))
        except (OSError, ValueError) as err:
            raise _disconnected(self.config.device, err) from err
        return self._read_nowait() if ready else []

    def _read_nowait(self) -> list[InputEvent]:
        self._require_open()
        try:
            return [InputEvent(e.sec, e.usec, e.type, e.code, e.value) for e in self._device.read()]
        except BlockingIOError:
            return []
        except OSError as err:
            raise _disconnected(self.config.device, err) from err

    def cue(self, on: bool) -> None:
        device = self._device
        if device is None:
            return
        try:
            caps = device.capabilities()
            if on and self.config.cue_sound and SND_BELL in caps.get(EV_SND, ()):
                device.write(EV_SND, SND_BELL, 1)
                device.syn()
                device.write(EV_SND, SND_BELL, 0)
                device.syn()
            led = LED_CODES.get(self.config.cue_led)
            if led is not None and led in caps.get(EV_LED, ()):
                device.set_led(led, 1 if on else 0)
        except OSError as err:  # a cue is a courtesy: never lose a reward over it
            log.debug("reward cue failed on %s: %s", self.config.device, err)

    def acknowledge(self, value: int) -> str:
        led = LED_CODES.get(self.config.ack_led)
        device = self._device
        if led is None or device is None:
            return ""
        try:
            if led not in device.capabilities().get(EV_LED, ()):
                return ""  # the device has no such LED: nothing to flash
            for _ in range(self.config.ack_flashes):
                device.set_led(led, 1)
                self._sleep(self.config.ack_flash_s)
                device.set_led(led, 0)
                self._sleep(self.config.ack_flash_s)
        except OSError as err:  # never lose a reward over it
            log.warning(
                "reward button: flashing %s on %s failed: %s", self.config.ack_led, self.config.device, err
            )
            return ""
        return f"{self.config.ack_led} flashed"


def _disconnected(device: str, err: BaseException) -> DeviceConnectionError:
    code = getattr(err, "errno", None)
    why = "unplugged (ENODEV)" if code == errno.ENODEV else str(err)
    return DeviceConnectionError(f"{device}: {why}")
