"""The operator's controls: input events (gamepad or keyboard, evdev codes) decoded into commands.

Pure: `TeleopDecoder.feed(event)` gives the command an event means, or None. A gamepad's d-pad comes
as an absolute hat axis (`ABS_HAT0X/Y`, -1 / 0 / +1) on most pads and as `BTN_DPAD_*` keys on others;
both decode to the same four directions. What a direction does depends on the phase (agent.teleop.session):
while placing the grasp it moves g, while setting a step it picks the type (left / right) and the
parameter (up / down).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from typing import Final

from agent.rewards.button import EV_KEY, KEY_PRESS, InputEvent

EV_SYN: Final = 0x00
EV_ABS: Final = 0x03
ABS_HAT0X: Final = 0x10
ABS_HAT0Y: Final = 0x11


class Command(enum.Enum):
    LEFT = "left"
    RIGHT = "right"
    UP = "up"
    DOWN = "down"
    DEEPER = "deeper"  # g along x, into the door
    SHALLOWER = "shallower"
    PREVIEW = "preview"  # run the step being set, at reduced speed
    ACCEPT = "accept"  # keep the previewed step; "yes" to a question
    REDO = "redo"  # take the previewed step back and set it again; "no" to a question
    OPENED = "opened"  # the demonstration opened the object
    NOT_OPENED = "not_opened"
    ABANDON = "abandon"  # end this demonstration now, keep it out; at a demo's start: end the session


# Linux input-event-codes.h
GAMEPAD_KEYS: Final[Mapping[int, Command]] = {
    304: Command.PREVIEW,  # BTN_SOUTH (A)
    305: Command.REDO,  # BTN_EAST (B)
    307: Command.ACCEPT,  # BTN_NORTH (X on Xbox-style pads, which swap the labels of X and Y)
    308: Command.ACCEPT,  # BTN_WEST (Y / X): either face button on top or left accepts
    310: Command.SHALLOWER,  # BTN_TL (LB)
    311: Command.DEEPER,  # BTN_TR (RB)
    314: Command.NOT_OPENED,  # BTN_SELECT (Back / View)
    315: Command.OPENED,  # BTN_START (Start / Menu)
    316: Command.ABANDON,  # BTN_MODE (Home / Guide)
    544: Command.UP,  # BTN_DPAD_UP
    545: Command.DOWN,
    546: Command.LEFT,
    547: Command.RIGHT,
}
KEYBOARD_KEYS: Final[Mapping[int, Command]] = {
    103: Command.UP,  # KEY_UP
    108: Command.DOWN,  # KEY_DOWN
    105: Command.LEFT,  # KEY_LEFT
    106: Command.RIGHT,  # KEY_RIGHT
    109: Command.DEEPER,  # KEY_PAGEDOWN
    104: Command.SHALLOWER,  # KEY_PAGEUP
    57: Command.PREVIEW,  # KEY_SPACE
    28: Command.ACCEPT,  # KEY_ENTER
    14: Command.REDO,  # KEY_BACKSPACE
    24: Command.OPENED,  # KEY_O
    49: Command.NOT_OPENED,  # KEY_N
    1: Command.ABANDON,  # KEY_ESC
}
KEY_BINDINGS: Final[Mapping[int, Command]] = {**GAMEPAD_KEYS, **KEYBOARD_KEYS}
# The key each command is sent as by `events_for` (a recorded gamepad stream).
GAMEPAD_CODE: Final[Mapping[Command, int]] = {
    Command.PREVIEW: 304,
    Command.REDO: 305,
    Command.ACCEPT: 307,
    Command.SHALLOWER: 310,
    Command.DEEPER: 311,
    Command.NOT_OPENED: 314,
    Command.OPENED: 315,
    Command.ABANDON: 316,
}
_HAT: Final[Mapping[tuple[int, int], Command]] = {
    (ABS_HAT0X, -1): Command.LEFT,
    (ABS_HAT0X, 1): Command.RIGHT,
    (ABS_HAT0Y, -1): Command.UP,  # evdev's hat y grows downwards
    (ABS_HAT0Y, 1): Command.DOWN,
}
_HAT_EVENT: Final[Mapping[Command, tuple[int, int]]] = {c: k for k, c in _HAT.items()}


class TeleopDecoder:
    """Input events -> commands: a key press (not its release or autorepeat) of a bound key, or a hat
    axis leaving its centre. Counts what it decoded and what it ignored (unbound keys)."""

    def __init__(self, bindings: Mapping[int, Command] = KEY_BINDINGS) -> None:
        self.bindings = dict(bindings)
        self.commands = 0
        self.unbound = 0

    def feed(self, event: InputEvent) -> Command | None:
        command: Command | None = None
        if event.type == EV_KEY and event.value == KEY_PRESS:
            command = self.bindings.get(event.code)
            if command is None:
                self.unbound += 1
        elif event.type == EV_ABS and event.value != 0:
            command = _HAT.get((event.code, 1 if event.value > 0 else -1))
        if command is not None:
            self.commands += 1
        return command


def events_for(
    commands: Iterable[Command], *, start_ns: int = 0, gap_ns: int = 200_000_000
) -> list[InputEvent]:
    """The gamepad events an operator's presses of `commands` make, `gap_ns` apart: a face or shoulder
    button pressed and released, the d-pad as its hat axis out and back, each followed by `SYN_REPORT`
    as the kernel reports it. The recorded-stream form of a demonstration."""
    events: list[InputEvent] = []
    for k, command in enumerate(commands):
        down, up = start_ns + k * gap_ns, start_ns + k * gap_ns + 1_000_000  # released 1 ms later
        if command in _HAT_EVENT:
            axis, value = _HAT_EVENT[command]
            events += _report(down, EV_ABS, axis, value) + _report(up, EV_ABS, axis, 0)
        else:
            code = GAMEPAD_CODE[command]
            events += _report(down, EV_KEY, code, KEY_PRESS) + _report(up, EV_KEY, code, 0)
    return events


def _report(stamp_ns: int, kind: int, code: int, value: int) -> list[InputEvent]:
    sec, usec = divmod(stamp_ns // 1000, 1_000_000)
    return [InputEvent(sec, usec, kind, code, value), InputEvent(sec, usec, EV_SYN, 0, 0)]
