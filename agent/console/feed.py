"""`ConsoleFeed`: the console's observer. As a `Tap` it sees every device report and loop event the
robot's hub fans out; `phase`, `progress` and `finished` are the loop's callbacks. It only stores
references into the `ConsoleState` (a driver's receive thread must not wait on the page)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import TYPE_CHECKING

from agent.base.ranger_codec import ID_SYSTEM_STATE
from agent.console.state import ConsoleState, Shot, TrialPoint, Trip
from agent.errors import ConfigError, DataError, DeviceError, OperatorNeededError
from agent.taps import CanDirection, Tap
from agent.types import GraspTarget

if TYPE_CHECKING:
    from agent.base.interface import WheelOdometry
    from agent.camera.interface import RGBDFrame
    from agent.loop import LoopProgress
    from agent.safety import JointCurrents
    from agent.trials.record import TrialRecord

REWARD_PHASE = "reward"
ANSWERING_SOURCES = ("button", "terminal")  # reward sources a person answers (the page shows the press)


class ConsoleFeed(Tap):
    """Writes what it is told into `state`; never reads a device."""

    def __init__(self, state: ConsoleState) -> None:
        self.state = state

    # ---- device streams: quiet updates, sent with the page's next tick

    def safety_limits(self, thresholds_a: tuple[float, ...]) -> None:
        with self.state.lock:
            self.state.fields.health.thresholds_a = tuple(thresholds_a)

    def camera_frame(self, frame: RGBDFrame) -> None:
        self.state.frame(frame)

    def joint_currents(self, sample: JointCurrents) -> None:
        health = self.state.fields.health
        # No lock (one reference store each, as state.frame); the age shown is since receipt, on this host.
        health.currents_a, health.currents_ns = sample.amps, time.monotonic_ns()

    def wheel_odometry(self, odom: WheelOdometry) -> None:
        self.state.fields.health.wheel_ns = time.monotonic_ns()

    def can_frame(
        self, stamp_ns: int, can_id: int, data: bytes, *, direction: CanDirection, is_extended: bool = False
    ) -> None:
        if direction == "rx" and can_id == ID_SYSTEM_STATE and not is_extended:
            health = self.state.fields.health
            health.base_status, health.base_status_ns = bytes(data), time.monotonic_ns()

    # ---- the loop's events

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        if kind == "reward_answer":
            self._answered(payload)
            return
        if kind not in ("grasp_target", "final_frame"):
            return
        seq = payload.get("frame_seq")
        frame = self.state.claim_frame(seq) if isinstance(seq, int) else None
        if frame is None:
            return
        with self.state.lock:
            f = self.state.fields
            index = f.trial_index if f.trial_index is not None else f.trials_done
            if kind == "grasp_target":
                target = GraspTarget(
                    p_base=_triple(payload.get("p_base")),
                    n_base=_triple(payload.get("n_base")),
                    source=str(payload.get("source", "")),
                )
                f.start, f.final = Shot(index, frame, target), None
            else:
                f.final = Shot(index, frame)
            self.state.changed()

    def _answered(self, payload: Mapping[str, object]) -> None:
        """A person's answer (button press or terminal), shown as received with its acknowledgement."""
        value = payload.get("value")
        if payload.get("source") not in ANSWERING_SOURCES or not isinstance(value, int):
            return
        with self.state.lock:
            self.state.fields.last_press = (value, time.time(), str(payload.get("acknowledged", "")))
            self.state.changed()

    def trial_started(self, *, run_dir: object, run_id: str, trial_index: int, stamp_ns: int) -> None:
        with self.state.lock:
            self.state.fields.run_id, self.state.fields.trial_index = run_id, trial_index
            self.state.changed()

    def trial_ended(self, record: TrialRecord) -> tuple[str, ...]:
        events = list(record.safety_events)
        if record.close is not None:
            events.extend(record.close.safety_events)
        with self.state.lock:
            f = self.state.fields
            f.trips.extend(Trip(record.trial_index, e.reason) for e in events)
            f.reward_window_wall_s = None
            reward = "none" if record.reward is None else f"{record.reward:+d}"
            f.last_reward = f"trial {record.trial_index + 1}: {reward} from {record.reward_source}"
            if record.reward_reason:
                f.last_reward += f" ({record.reward_reason})"
            self.state.changed()
        return ()

    def trial_aborted(self, stamp_ns: int, reason: str) -> None:
        with self.state.lock:
            self.state.fields.reward_window_wall_s = None
            self.state.fields.last_reward = f"trial dropped: {reason}"
            self.state.changed()

    # ---- the loop's callbacks (the main thread)

    def phase(self, name: str, trials_done: int, policy_version: int | None = None) -> None:
        with self.state.lock:
            f = self.state.fields
            f.phase, f.phase_wall_s, f.trials_done = name, time.time(), trials_done
            if name != "update":
                f.trial_index = trials_done
            if policy_version is not None:
                f.policy_version = policy_version
            f.reward_window_wall_s = f.phase_wall_s if name == REWARD_PHASE else None
            self.state.changed()

    def progress(self, p: LoopProgress) -> None:
        point = TrialPoint(p.trial_number, p.iteration, p.reward, p.successes, p.rewarded)
        with self.state.lock:
            f = self.state.fields
            f.curve.append(point)
            f.trials_done, f.policy_version = p.trial_number, p.policy_version
            f.phase, f.reward_window_wall_s = "committed", None
            self.state.changed()

    def finished(self, err: BaseException | None) -> None:
        """The run ended: done (`err` None) or stopped by `err`; says why and what to do next."""
        reason, advice = stop_text(err)
        with self.state.lock:
            f = self.state.fields
            f.stopped, f.stop_reason, f.stop_advice = True, reason, advice
            f.phase, f.reward_window_wall_s = ("done" if err is None else "stopped"), None
            self.state.changed()


def stop_text(err: BaseException | None) -> tuple[str, str]:
    """(why the run ended, what the operator does next), by the exit status the service acts on."""
    if err is None:
        return "the run finished", "nothing: the run is done; its trials are in the run folder"
    text = str(err) or type(err).__name__
    if isinstance(err, KeyboardInterrupt | SystemExit) or type(err).__name__ == "StopRequested":
        return f"stopped on request ({text})", "the next start resumes the run; the trial in flight is redone"
    if isinstance(err, ConfigError | DataError | OperatorNeededError):
        return text, "a person must act first (the journal says what); the service does not restart"
    if isinstance(err, DeviceError):
        return text, "a device fault: check the robot; the service restarts and resumes the run"
    return text, "see the journal (journalctl -u owmm-agent); the service restarts and resumes the run"


def _triple(value: object) -> tuple[float, float, float]:
    if isinstance(value, tuple | list) and len(value) == 3:
        return (float(value[0]), float(value[1]), float(value[2]))
    return (float("nan"), float("nan"), float("nan"))
