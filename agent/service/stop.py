"""The stop on SIGTERM and SIGINT: unwind at once (motion zeroed, devices closed), within a hard bound.

The first signal raises `StopRequested` in the main thread, where the loop and the drivers' callers
run: it unwinds like KeyboardInterrupt through every `except BaseException: stop_all()` and every
`with robot:` (whose close zeroes base and arm before it closes anything), so the trial in flight is
dropped exactly as after a crash and redone on resume. Further signals are ignored: a second Ctrl-C
must not cut the closing short. If the unwinding has not finished `deadline_s` after the first
signal (a close that hangs), the process exits at once with the same status; the firmware's own
timeouts and the kernel's CAN_BCM dead-man hold motion at zero from there.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from agent.service.exits import exit_for_signal
from agent.stop_signal import note_stop_raised

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
# Below the unit's TimeoutStopSec (15 s), above the drivers' own bounded joins (each well under 2 s).
STOP_DEADLINE_S = 5.0


class StopRequested(BaseException):
    """Raised in the main thread by SIGTERM or SIGINT; a BaseException so `except Exception` lets it pass."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return exit_for_signal(self.signum)


class _Deadline:
    """A one-shot bound on the unwinding, started by the first signal and cancelled when it is done."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def started(self) -> bool:
        return self._thread is not None

    def start(self, signum: int) -> None:
        self._thread = threading.Thread(
            target=self._wait, args=(signum,), name="owmm-stop-deadline", daemon=True
        )
        self._thread.start()

    def _wait(self, signum: int) -> None:
        if self._done.wait(self.seconds):
            return
        # Not through logging: its handler lock may be held by the very call that hangs.
        sys.stderr.write(f"owmm: devices not closed {self.seconds:.1f} s after the stop signal; exiting\n")
        sys.stderr.flush()
        os._exit(exit_for_signal(signum))

    def cancel(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join()


def request_stop() -> None:
    """Stop this process as SIGTERM does (the operator console's stop control): the signal goes to the
    main thread's handler, so the unwinding, the deadline and the exit status are the signal's own."""
    log.warning("stop requested from within the process: sending SIGTERM to itself")
    os.kill(os.getpid(), signal.SIGTERM)


@contextmanager
def stop_on_signals(*, deadline_s: float = STOP_DEADLINE_S) -> Iterator[None]:
    """Within the block, SIGTERM and SIGINT raise `StopRequested` (the first one only). The previous
    handlers come back on leaving it. Outside the main thread (a host program) this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    deadline = _Deadline(deadline_s)

    def handler(signum: int, frame: FrameType | None) -> None:
        if deadline.started:
            log.warning("%s again: already stopping", signal.Signals(signum).name)
            return
        deadline.start(signum)
        stop = StopRequested(signum)
        note_stop_raised(stop)  # for a driver whose vendor SDK swallows it (`agent.stop_signal`)
        raise stop

    previous = {signum: signal.signal(signum, handler) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
        deadline.cancel()
