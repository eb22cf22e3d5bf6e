"""`ConsoleState`: the snapshot of the run that the page reads; written by the console's tap and the
loop's callbacks, read by the server's threads. Only references and small numbers are stored here:
whatever costs time (PNG encoding, CAN decoding, JSON) is done by the reader, never by the writer,
which may be a driver's receive thread or the loop itself."""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from agent.camera.interface import RGBDFrame
from agent.types import GraspTarget

if TYPE_CHECKING:
    from agent.loop.corrections import RewardCorrections

MAX_TRIPS = 50  # the page lists the newest ones; a run of hundreds of trips is read in the journal


@dataclass(frozen=True, kw_only=True)
class RunInfo:
    """What the run is: fixed when the console is built."""

    object_id: str
    iterations: int
    rollouts_per_iteration: int
    reward_kind: str
    window_s: float | None  # the button's reward window; None for a source that needs no press
    press_meaning: tuple[tuple[str, str], ...]  # (keys, what a press on them records)


@dataclass(frozen=True)
class TrialPoint:
    """One committed trial on the success curve."""

    trial_number: int
    iteration: int
    reward: int | None
    successes: int
    rewarded: int


@dataclass(frozen=True)
class Trip:
    trial_index: int
    reason: str


@dataclass(frozen=True)
class Shot:
    """An image the page shows: I_s (with its grasp target) or I_f."""

    trial_index: int
    frame: RGBDFrame
    target: GraspTarget | None = None


@dataclass
class Health:
    """The newest device reports, as they came (decoded by the reader); `*_ns`: `time.monotonic_ns()`
    at receipt, so that ages are on this host's clock whatever clock the robot runs on."""

    thresholds_a: tuple[float, ...] = ()
    currents_a: tuple[float, ...] = ()
    currents_ns: int | None = None
    wheel_ns: int | None = None
    base_status: bytes | None = None  # the Ranger's 0x211 payload, hardware only
    base_status_ns: int | None = None


@dataclass
class Fields:
    """Everything the page shows; mutated only under `ConsoleState.lock`."""

    run_id: str = ""
    phase: str = "starting"
    phase_wall_s: float = field(default_factory=time.time)
    trials_done: int = 0
    trial_index: int | None = None
    policy_version: int | None = None
    reward_window_wall_s: float | None = None  # when the reward phase began; None outside it
    last_reward: str = ""
    curve: list[TrialPoint] = field(default_factory=list)
    trips: deque[Trip] = field(default_factory=lambda: deque(maxlen=MAX_TRIPS))
    start: Shot | None = None
    final: Shot | None = None
    stop_reason: str = ""
    stop_advice: str = ""
    stopped: bool = False
    health: Health = field(default_factory=Health)
    # the reward source's last answer: (value, wall-clock time of the answer, how the device acknowledged)
    last_press: tuple[int, float, str] | None = None
    corrections_seen_ns: int = 0  # the newest applied correction already on the curve


class ConsoleState:
    """The shared snapshot. `changed()` wakes the page's streams for what a person waits on (a phase,
    a trial, an image); the device streams change fields quietly and go out with the next tick."""

    def __init__(self, run: RunInfo) -> None:
        self.run = run
        self.lock = threading.Lock()
        self.fields = Fields()
        self.version = 0
        self._changed = threading.Condition(self.lock)
        self._last_frame: RGBDFrame | None = None
        self.corrections: RewardCorrections | None = None  # the server's mailbox, read by the snapshot

    def corrections_changed(self) -> None:
        """The mailbox changed: wake the pages, and put an applied correction on the success curve."""
        last = None if self.corrections is None else self.corrections.view()[1]
        with self.lock:
            f = self.fields
            if last is not None and last.status == "applied" and last.wall_time_ns > f.corrections_seen_ns:
                f.corrections_seen_ns = last.wall_time_ns
                f.curve = _corrected(f.curve, last.trial_index + 1, last.original, last.corrected)
                value = f"{last.corrected:+d}" if last.corrected else "0"
                f.last_reward = f"trial {last.trial_index + 1}: {value}, corrected from the console"
            self.changed()

    def changed(self) -> None:
        """Call with `lock` held."""
        self.version += 1
        self._changed.notify_all()

    def wait_changed(self, seen: int, timeout_s: float) -> int:
        """The version once it differs from `seen`, or after `timeout_s`."""
        with self.lock:
            self._changed.wait_for(lambda: self.version != seen, timeout_s)
            return self.version

    def wake(self) -> None:
        """Wake every waiting stream (the server is closing)."""
        with self.lock:
            self.changed()

    # ---- camera frames: the newest reference only, claimed as I_s or I_f by the loop's events

    def frame(self, frame: RGBDFrame) -> None:
        self._last_frame = frame  # one reference store: atomic under the GIL, no lock on the read path

    def claim_frame(self, seq: int) -> RGBDFrame | None:
        frame = self._last_frame
        return frame if frame is not None and frame.seq == seq else None


def _corrected(
    curve: list[TrialPoint], number: int, original: int | None, corrected: int
) -> list[TrialPoint]:
    """The curve with trial `number`'s reward changed, and the running counts from it on."""
    wins = int(corrected == 1) - int(original == 1)
    rewarded = int(original is None)
    out: list[TrialPoint] = []
    for point in curve:
        p = replace(point, reward=corrected) if point.trial_number == number else point
        if p.trial_number >= number:
            p = replace(p, successes=p.successes + wins, rewarded=p.rewarded + rewarded)
        out.append(p)
    return out
