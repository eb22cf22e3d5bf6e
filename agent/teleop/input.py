"""The operator's input device behind the reward button's narrow `EventReader` interface.

Backends: the evdev device itself (the reward button's `EvdevReader`), a recorded stream held in
memory (`RecordedEvents`, tests), and a recorded stream read from a file or a named pipe as it comes
(`StreamedEvents`, one event per line as JSON `[sec, usec, type, code, value]`: `owmm demos record
--events`). `CapturingReader` writes what a live device gave to such a file, so a demonstration given
once by hand can be replayed.
"""

from __future__ import annotations

import json
import os
import select
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO

from agent.errors import DataError
from agent.rewards.button import ButtonConfig, EvdevReader, EventReader, InputEvent
from agent.teleop.config import TeleopConfig


class InputExhaustedError(DataError):
    """A recorded stream has no more events: the demonstration in progress cannot go on."""


def open_device(config: TeleopConfig) -> EventReader:
    """The unopened evdev reader of `config.device` (the reward button's device layer)."""
    return EvdevReader(ButtonConfig(device=config.device, grab=config.grab, cue_sound=False, cue_led=""))


def encode_events(events: Iterable[InputEvent]) -> str:
    return "".join(json.dumps(list(e)) + "\n" for e in events)


def decode_event(line: str, where: str) -> InputEvent:
    try:
        sec, usec, kind, code, value = (int(v) for v in json.loads(line))
    except (ValueError, TypeError) as err:
        raise DataError(
            f"{where}: not an input event [sec, usec, type, code, value]: {line.strip()!r}"
        ) from err
    return InputEvent(sec, usec, kind, code, value)


def write_events(path: Path, events: Iterable[InputEvent]) -> None:
    path.write_text(encode_events(events))


class RecordedEvents(EventReader):
    """A recorded stream: each `read` gives the next event. Raises `InputExhaustedError` once it has none
    left, so a script that ends mid-demonstration ends it rather than hanging."""

    def __init__(self, events: Sequence[InputEvent]) -> None:
        self._events = list(events)
        self._next = 0

    def _open(self) -> None:
        pass

    @property
    def left(self) -> int:
        return len(self._events) - self._next

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def drain(self) -> int:
        return 0  # a recorded stream was pressed for what comes next: nothing in it is stale

    def read(self, timeout_s: float) -> list[InputEvent]:
        self._require_open()
        if self._next >= len(self._events):
            raise InputExhaustedError("the recorded input stream has ended")
        self._next += 1
        return [self._events[self._next - 1]]


class StreamedEvents(EventReader):
    """Events from a file or a named pipe, one JSON line each, read as they arrive (unbuffered: a pipe's
    next line is waited for with `select`). The end of the file (or the writer closing the pipe) is
    `InputExhaustedError`; a pipe with nothing yet waits."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None
        self._buffer = b""
        self._line = 0
        self._ended = False

    def _open(self) -> None:
        try:
            self._fd = os.open(self.path, os.O_RDONLY)  # a pipe: waits for its writer
        except OSError as err:
            raise DataError(f"{self.path}: cannot read the input events: {err}") from err

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def drain(self) -> int:
        return 0

    def read(self, timeout_s: float) -> list[InputEvent]:
        self._require_open()
        assert self._fd is not None
        if b"\n" not in self._buffer and not self._ended:
            ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
            if not ready:
                return []
            chunk = os.read(self._fd, 65536)
            self._buffer += chunk
            self._ended = not chunk
        events: list[InputEvent] = []
        *lines, self._buffer = self._buffer.split(b"\n")
        if self._ended and self._buffer:
            lines, self._buffer = [*lines, self._buffer], b""
        for raw in lines:
            self._line += 1
            if raw.strip():
                events.append(decode_event(raw.decode("utf-8", "replace"), f"{self.path}:{self._line}"))
        if not events and self._ended:
            raise InputExhaustedError(f"{self.path}: the recorded input stream has ended")
        return events


class CapturingReader(EventReader):
    """Another reader's events, each also appended to `path` (flushed per event) as it is read."""

    def __init__(self, inner: EventReader, path: Path) -> None:
        self.inner = inner
        self.path = path
        self._out: IO[str] | None = None

    def _open(self) -> None:
        self.inner.open()
        self._out = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in _close)

    def _close(self) -> None:
        try:
            self.inner.close()
        finally:
            if self._out is not None:
                self._out.close()
                self._out = None

    def now_ns(self) -> int:
        return self.inner.now_ns()

    def drain(self) -> int:
        return self.inner.drain()

    def read(self, timeout_s: float) -> list[InputEvent]:
        events = self.inner.read(timeout_s)
        if events and self._out is not None:
            self._out.write(encode_events(events))
            self._out.flush()
            os.fsync(self._out.fileno())
        return events
