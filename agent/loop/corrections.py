"""`RewardCorrections`: the operator's "correct the last reward", handed from the console's HTTP threads
to the adaptation loop, which alone touches the run folder.

The rule: only the most recent committed trial may be corrected, and only until the update that
learns from it builds its batch. The console's thread only posts a request here and waits for the
answer; the loop drains the requests at its own points (after each committed trial, as each phase
begins, and just before it builds an update's batch, when it also seals the trial: a request after that
is refused at once, as `409 Conflict`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from agent.errors import DataError
from agent.trials.store import TrialStore

log = logging.getLogger(__name__)

CorrectionStatus = Literal["applied", "refused", "queued"]


@dataclass(frozen=True, kw_only=True)
class Correctable:
    """The last committed trial: its index (0-based), its reward as it stands, and why its reward
    cannot be corrected (`refusal`; "" when it can)."""

    trial_index: int
    reward: int | None
    refusal: str = ""


@dataclass(frozen=True, kw_only=True)
class CorrectionResult:
    """What became of one request. `original` is the reward before it (None also when unknown)."""

    status: CorrectionStatus
    trial_index: int
    corrected: int
    original: int | None = None
    message: str = ""
    wall_time_ns: int = field(default_factory=time.time_ns)


@dataclass
class _Request:
    trial_index: int
    reward: int
    source: str
    done: threading.Event = field(default_factory=threading.Event)
    result: CorrectionResult | None = None


class RewardCorrections:
    """The mailbox. `submit` is for any thread (the console's); `offer`, `drain` and `seal` are the
    loop's. `on_change` is called (on the thread that changed it) whenever `view()` would differ."""

    def __init__(self, *, on_change: Callable[[], None] | None = None) -> None:
        self.on_change = on_change
        self._lock = threading.Lock()
        self._requested = threading.Condition(self._lock)
        self._correctable: Correctable | None = None
        self._pending: list[_Request] = []
        self._last: CorrectionResult | None = None

    # ---- any thread

    def view(self) -> tuple[Correctable | None, CorrectionResult | None]:
        """(what a correction would change now, the last request's outcome)."""
        with self._lock:
            return self._correctable, self._last

    def submit(
        self, trial_index: int, reward: int, *, source: str = "console", wait_s: float = 5.0
    ) -> CorrectionResult:
        """Ask for trial `trial_index`'s reward to become `reward`. Refused at once unless it is the
        trial `view()` names; otherwise the loop's answer, or "queued" when the loop has not reached a
        drain point within `wait_s` (it applies it there; `view()` shows the outcome)."""
        if reward not in (-1, 0, 1):
            return self._finish(None, CorrectionResult(
                status="refused", trial_index=trial_index, corrected=reward,
                message=f"reward {reward!r}: expected -1, 0 or +1",
            ))  # fmt: skip
        with self._lock:
            now = self._correctable
            if now is None or now.trial_index != trial_index or now.refusal:
                refused = CorrectionResult(
                    status="refused",
                    trial_index=trial_index,
                    corrected=reward,
                    message=_not_correctable(trial_index, now),
                )
                self._last = refused
            else:
                request = _Request(trial_index, reward, source)
                self._pending.append(request)
                self._requested.notify_all()
                refused = None
                queued = self._last = CorrectionResult(
                    status="queued",
                    trial_index=trial_index,
                    corrected=reward,
                    original=now.reward,
                    message=f"queued: the loop applies it to trial {trial_index + 1} at its next step",
                )
        self._changed()
        if refused is not None:
            return refused
        if request.done.wait(wait_s):
            assert request.result is not None
            return request.result
        return queued

    # ---- the loop's thread

    def offer(self, trial_index: int, reward: int | None, *, refusal: str = "") -> None:
        """Trial `trial_index` was committed: from now on it is the one a correction changes, unless
        `refusal` says why its reward is not the operator's to correct (a safety trip's -1)."""
        with self._lock:
            self._correctable = Correctable(trial_index=trial_index, reward=reward, refusal=refusal)
        self._changed()

    def wait_for_request(self, timeout_s: float) -> bool:
        """Whether a request waits to be drained, within `timeout_s` (for a loop with nothing else to do)."""
        with self._lock:
            return self._requested.wait_for(lambda: bool(self._pending), timeout_s)

    def drain(self, store: TrialStore) -> None:
        """Apply every request waiting (the loop calls this at its drain points)."""
        with self._lock:
            pending, self._pending = self._pending, []
        for request in pending:
            self._apply(store, request)

    def seal(self, store: TrialStore) -> None:
        """An update is about to build its batch: apply what waits, then refuse any later request for
        the trials it uses (the most recent is among them)."""
        with self._lock:
            pending, self._pending = self._pending, []
            self._correctable = None
        for request in pending:
            self._apply(store, request)
        self._changed()

    def end(self) -> None:
        """The run ended: nothing is open to correction, and what still waits is refused."""
        with self._lock:
            pending, self._pending = self._pending, []
            self._correctable = None
        for request in pending:
            request.result = CorrectionResult(
                status="refused",
                trial_index=request.trial_index,
                corrected=request.reward,
                message="the run ended before the loop applied it",
            )
            self._finish(request, request.result)
        self._changed()

    def _apply(self, store: TrialStore, request: _Request) -> None:
        index = request.trial_index
        try:
            original = store.summary(index).reward
            record = store.correct_reward(
                index, request.reward, wall_time_ns=time.time_ns(), source=request.source
            )
        except (DataError, OSError) as err:  # the record is as it was (an atomic rewrite); the run goes on
            result = CorrectionResult(
                status="refused", trial_index=index, corrected=request.reward, message=str(err)
            )
            log.warning("reward correction of trial %d refused: %s", index, err)
        else:
            result = CorrectionResult(
                status="applied",
                trial_index=index,
                corrected=request.reward,
                original=original,
                message=f"trial {index + 1}: reward {_signed(original)} -> {_signed(request.reward)} "
                f"({request.source})",
            )
            log.warning("reward of trial %d corrected from %s to %s by the %s", index, _signed(original),
                        _signed(request.reward), request.source)  # fmt: skip
            with self._lock:
                if self._correctable is not None and self._correctable.trial_index == index:
                    self._correctable = Correctable(trial_index=index, reward=record.reward)
        request.result = result
        self._finish(request, result)

    def _finish(self, request: _Request | None, result: CorrectionResult) -> CorrectionResult:
        with self._lock:
            self._last = result
        if request is not None:
            request.done.set()
        self._changed()
        return result

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()


def _signed(reward: int | None) -> str:
    return "none" if reward is None else f"{reward:+d}" if reward else "0"


def _not_correctable(index: int, now: Correctable | None) -> str:
    if now is None:
        return (
            f"trial {index + 1} cannot be corrected: no trial is open to correction (an update has used "
            "the last one, or none is committed since the run started)"
        )
    if index == now.trial_index:
        return f"trial {index + 1} cannot be corrected: {now.refusal}"
    if index < now.trial_index:
        return f"trial {index + 1} cannot be corrected: only the last trial ({now.trial_index + 1}) can"
    return f"trial {index + 1} cannot be corrected: it is not committed (the last is {now.trial_index + 1})"
