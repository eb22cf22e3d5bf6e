"""`StreamingCamera`: the behaviour every streaming camera backend shares.

A capture thread (`owmm-camera-capture`) pulls frames from the backend's `_grab` hook into a one-slot
buffer that serves the three reads; a watchdog thread (`owmm-camera-watchdog`) notices when no frame
has arrived for `stall_timeout_s`, reports it and restarts the stream (long-running RealSense
pipelines are known to stall after hours to days). Backends implement `_start_stream`,
`_stop_stream` and `_grab`.
"""

from __future__ import annotations

import logging
import math
import threading
from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.camera.interface import Camera, CameraIntrinsics, RGBDFrame
from agent.clock import Clock, WallClock
from agent.errors import DeviceError, DeviceTimeoutError, StaleDataError

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class StreamConfig:
    """Timing of the capture loop and the stall watchdog (seconds)."""

    grab_timeout_s: float = 0.5  # one `_grab` call waits at most this long
    stall_timeout_s: float = 2.0  # no frame for this long is a stall: report and restart
    watchdog_period_s: float = 0.2
    retry_delay_s: float = 0.05  # after a failed grab, before the next one
    # close() waits this long for each thread: a backend whose `_grab` or restart ignores its timeout
    # (a wedged USB driver) must not hang the agent's shutdown; such a thread is reported, not waited for
    join_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for name in (
            "grab_timeout_s",
            "stall_timeout_s",
            "watchdog_period_s",
            "retry_delay_s",
            "join_timeout_s",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive duration in s")
        if self.watchdog_period_s > self.stall_timeout_s:
            raise ValueError(
                f"watchdog_period_s = {self.watchdog_period_s}: expected at most stall_timeout_s "
                f"({self.stall_timeout_s}), or a stall is noticed late"
            )
        if self.join_timeout_s < self.grab_timeout_s:
            raise ValueError(
                f"join_timeout_s = {self.join_timeout_s}: expected at least grab_timeout_s "
                f"({self.grab_timeout_s}), or close gives up on a capture thread that would have stopped"
            )


class CapturedFrame(NamedTuple):
    """What a backend's `_grab` returns; the base adds `seq`, and the clock's time if `stamp_ns` is None."""

    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    intrinsics: CameraIntrinsics
    stamp_ns: int | None = None


class StallEvent(NamedTuple):
    """A stall the watchdog saw: when, how long the camera had been silent, and whether the restart worked."""

    stamp_ns: int
    silent_s: float
    restarted: bool
    error: str = ""


StallHandler = Callable[[StallEvent], None]


class StreamingCamera(Camera):
    """A camera whose backend delivers frames into a buffer that the three reads share."""

    def __init__(
        self, *, stream: StreamConfig, clock: Clock | None = None, on_stall: StallHandler | None = None
    ) -> None:
        self.stream_config = stream
        self._clock = clock or WallClock()
        self._on_stall = on_stall
        self._cond = threading.Condition()
        self._latest: RGBDFrame | None = None
        self._seq = 0
        self._last_returned_seq = 0
        self._last_arrival_ns = 0
        self._stop = threading.Event()
        self._stream_lock = threading.Lock()  # serialises start/stop of the backend stream
        self._threads: list[threading.Thread] = []
        self.stall_count = 0
        self.restart_count = 0
        self.dropped_count = 0  # grabs that failed with an error (not a plain timeout)

    # --- hooks ---------------------------------------------------------------------------------
    @abstractmethod
    def _start_stream(self) -> None:
        """Start delivering frames; `DeviceError` on failure."""

    @abstractmethod
    def _stop_stream(self) -> None:
        """Stop the stream; must not raise, and may be called while `_grab` is blocked in another thread."""

    @abstractmethod
    def _grab(self, timeout_s: float) -> CapturedFrame:
        """The next frame from the stream; `DeviceTimeoutError` if none came within `timeout_s`."""

    # --- lifecycle -----------------------------------------------------------------------------
    def _open(self) -> None:
        with self._stream_lock:
            self._start_stream()
        self._stop.clear()
        self._last_arrival_ns = self._clock.now_ns()
        self._threads = [
            threading.Thread(target=self._capture_loop, name="owmm-camera-capture", daemon=True),
            threading.Thread(target=self._watchdog_loop, name="owmm-camera-watchdog", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _close(self) -> None:
        self._stop.set()
        bound_s = self.stream_config.join_timeout_s
        # The watchdog holds this lock while it restarts the stream; a restart that hangs must not
        # hang close as well.
        if self._stream_lock.acquire(timeout=bound_s):
            try:
                self._stop_stream()
            finally:
                self._stream_lock.release()
        else:
            log.error(
                "%s: a stream restart still runs after %.1f s; closing without stopping it",
                type(self).__name__,
                bound_s,
            )
        with self._cond:
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout=bound_s)
            if thread.is_alive():
                log.error(
                    "%s: thread %s did not stop within %.1f s; left behind (daemon)",
                    type(self).__name__,
                    thread.name,
                    bound_s,
                )
        self._threads = []

    # --- reads ---------------------------------------------------------------------------------
    def read(self, timeout_s: float = 1.0) -> RGBDFrame:
        self._require_open()
        with self._cond:
            return self._wait_newer_than(self._seq, timeout_s)

    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        self._require_open()
        with self._cond:
            return self._wait_newer_than(self._last_returned_seq, timeout_s)

    def read_latest(self, max_age_s: float) -> RGBDFrame:
        self._require_open()
        with self._cond:
            frame = self._latest
            if frame is None:
                raise StaleDataError(f"{type(self).__name__} has delivered no frame yet")
            age_s = (self._clock.now_ns() - frame.stamp_ns) * 1e-9
            if age_s > max_age_s:
                raise StaleDataError(f"newest frame is {age_s:.3f} s old (max {max_age_s} s)")
            self._last_returned_seq = max(self._last_returned_seq, frame.seq)
            return frame

    def _wait_newer_than(self, seq: int, timeout_s: float) -> RGBDFrame:
        if not self._cond.wait_for(lambda: self._seq > seq or self._stop.is_set(), timeout=timeout_s):
            raise DeviceTimeoutError(f"{type(self).__name__}: no new frame within {timeout_s} s")
        frame = self._latest
        if self._stop.is_set() or frame is None:
            raise DeviceTimeoutError(f"{type(self).__name__} closed while waiting for a frame")
        self._last_returned_seq = frame.seq
        return frame

    # --- threads -------------------------------------------------------------------------------
    def _capture_loop(self) -> None:
        while not self._stop.is_set():
            try:
                captured = self._grab(self.stream_config.grab_timeout_s)
            except DeviceTimeoutError:
                continue
            except Exception as err:  # a failed grab, or a backend bug that must not end capture
                if self._stop.is_set():
                    break
                self.dropped_count += 1
                if isinstance(err, DeviceError):
                    log.debug("%s: grab failed: %s", type(self).__name__, err)
                else:
                    log.exception("%s: unexpected error in a grab; dropped", type(self).__name__)
                self._stop.wait(self.stream_config.retry_delay_s)
                continue
            self._publish(captured)

    def _publish(self, captured: CapturedFrame) -> None:
        now_ns = self._clock.now_ns()
        stamp_ns = now_ns if captured.stamp_ns is None else captured.stamp_ns
        with self._cond:
            self._seq += 1
            self._latest = RGBDFrame(
                stamp_ns=stamp_ns,
                seq=self._seq,
                rgb=captured.rgb,
                depth_m=captured.depth_m,
                intrinsics=captured.intrinsics,
            )
            self._last_arrival_ns = now_ns
            self._cond.notify_all()

    def _watchdog_loop(self) -> None:
        period = self.stream_config.watchdog_period_s
        while not self._stop.wait(period):
            now_ns = self._clock.now_ns()
            with self._cond:
                silent_s = (now_ns - self._last_arrival_ns) * 1e-9
            if silent_s >= self.stream_config.stall_timeout_s:
                self._handle_stall(now_ns, silent_s)

    def _handle_stall(self, now_ns: int, silent_s: float) -> None:
        self.stall_count += 1
        log.warning("%s: no frame for %.2f s, restarting the stream", type(self).__name__, silent_s)
        error = ""
        with self._stream_lock:
            if self._stop.is_set():
                return
            self._stop_stream()
            try:
                self._start_stream()
            except DeviceError as err:
                error = str(err)
                log.error("%s: restart after a stall failed: %s", type(self).__name__, err)
            else:
                self.restart_count += 1
        with self._cond:
            self._last_arrival_ns = self._clock.now_ns()  # give the new stream a full stall timeout
        if self._on_stall is not None:
            try:
                self._on_stall(
                    StallEvent(stamp_ns=now_ns, silent_s=silent_s, restarted=not error, error=error)
                )
            except Exception:
                log.exception("stall handler raised")
