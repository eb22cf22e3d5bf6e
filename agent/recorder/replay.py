"""The agent's decisions re-made from a recorded trial, and compared with what was recorded.

Pure functions over a `RecordedTrial` and the decision makers (a safety monitor's thresholds, a grasp
function, a sampler, a reward function): no devices, no files. `agent.recorder.replay_run` builds the
decision makers from the run's config, folder and checkpoint; `owmm replay` prints the result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, NamedTuple

from agent.camera.interface import RGBDFrame
from agent.perception.geometry import PerceptionError
from agent.recorder.read import Event, RecordedTrial
from agent.safety import JointCurrents, SafetyEvent, SafetyMonitor
from agent.types import GraspTarget, PrimitiveType

Verdict = Literal["same", "differs", "not replayable"]

# Floats that went through JSON come back exactly; what is re-computed on another machine (BLAS
# threads, a GPU) may differ in the last bits. Past this a value differs.
ABS_TOL = 1e-6


class Decision(NamedTuple):
    """One decision: what the trial recorded, what the replay made of the same inputs, and the verdict
    (with why, for a decision that cannot be replayed)."""

    name: str
    recorded: str
    replayed: str
    verdict: Verdict
    why: str = ""


def not_replayable(name: str, recorded: str, why: str) -> Decision:
    return Decision(name, recorded, "-", "not replayable", why)


def compared(name: str, recorded: str, replayed: str, same: bool) -> Decision:
    return Decision(name, recorded, replayed, "same" if same else "differs")


def differs(decisions: Sequence[Decision]) -> bool:
    return any(d.verdict == "differs" for d in decisions)


# ---- the safety monitor ---------------------------------------------------------------------------------


def monitor_trips(
    currents: Sequence[JointCurrents], thresholds_a: Sequence[float]
) -> tuple[SafetyEvent, ...]:
    """Every trip a fresh `SafetyMonitor` makes on `currents`, in order. The real monitor stays latched
    until the loop clears it, which the bag does not record: here it is cleared as soon as the currents
    are back under every limit, so each run of over-limit reports is one trip, at its first report."""
    monitor = SafetyMonitor(thresholds_a)
    trips: list[SafetyEvent] = []
    for sample in currents:
        if monitor.tripped:
            if all(abs(a) <= t for a, t in zip(sample.amps, monitor.thresholds_a, strict=False)):
                monitor.reset()
            continue
        event = monitor.check(sample)
        if event is not None:
            trips.append(event)
    return tuple(trips)


def trips_before_reward(trial: RecordedTrial, trips: Sequence[SafetyEvent]) -> tuple[SafetyEvent, ...]:
    """The trips that decide the trial's reward: those up to I_f (the `final_frame` event), which is
    captured just before the reward is asked; the close comes after it, and its trips are its own.
    A trial without I_f (failed, aborted) has no close after it: all of them."""
    final = trial.first("final_frame")
    return tuple(trips) if final is None else tuple(t for t in trips if t.stamp_ns <= final.stamp_ns)


def _trip_text(e: SafetyEvent | None) -> str:
    if e is None:
        return "no trip"
    if e.joint is None:
        return f"{e.reason} at {e.stamp_ns} ns"
    return f"joint {e.joint} {e.value_a:.3f} A > {e.threshold_a:.3f} A at {e.stamp_ns} ns"


def recorded_trips(trial: RecordedTrial) -> tuple[SafetyEvent, ...]:
    return tuple(SafetyEvent(**e.body) for e in trial.of_kind("safety_trip"))


def replay_safety(
    trial: RecordedTrial,
    thresholds_a: Sequence[float] | None,
    *,
    replayed: Sequence[SafetyEvent] | None = None,
) -> list[Decision]:
    """The first current trip, and the number of trips, against the recorded ones. A recorded trip
    without a joint (a controller's collision error, an executor's own stop) is not from the currents.
    `replayed`: the monitor's trips on the bag's currents if the caller already has them
    (`monitor_trips`), so one replay runs the monitor once."""
    recorded = recorded_trips(trial)
    current_trips = [e for e in recorded if e.joint is not None]
    other = [e for e in recorded if e.joint is None]
    first = _trip_text(current_trips[0] if current_trips else None)
    if thresholds_a is None:
        why = "the bag does not name the current thresholds (give --thresholds)"
        return [not_replayable("safety: first current trip", first, why)]
    if not trial.currents:
        return [not_replayable("safety: first current trip", first, "no /arm/joint_states in the bag")]
    if replayed is None:
        replayed = monitor_trips(trial.currents, thresholds_a)
    decisions = [
        compared(
            "safety: first current trip",
            first,
            _trip_text(replayed[0] if replayed else None),
            _same_trip(current_trips[0] if current_trips else None, replayed[0] if replayed else None),
        ),
        compared(
            "safety: current trips",
            str(len(current_trips)),
            str(len(replayed)),
            len(current_trips) == len(replayed),
        ),
    ]
    decisions += [
        not_replayable("safety: other trip", _trip_text(e), "not a current trip: the bag has no input for it")
        for e in other
    ]
    return decisions


def _same_trip(a: SafetyEvent | None, b: SafetyEvent | None) -> bool:
    if a is None or b is None:
        return a is b
    return (a.stamp_ns, a.joint) == (b.stamp_ns, b.joint) and _close(a.value_a, b.value_a)


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=0.0, abs_tol=ABS_TOL)


# ---- perception ----------------------------------------------------------------------------------------

GraspFunction = Callable[[RGBDFrame], GraspTarget]  # raises PerceptionError for a refused frame


def frame_of(trial: RecordedTrial, event: Event) -> RGBDFrame | None:
    """The frame an event was stamped with (its seq from the event), or None when it is not in the bag."""
    frame = trial.frames.get(event.stamp_ns)
    return None if frame is None else frame._replace(seq=int(event.body.get("frame_seq", 0)))


def _target_text(p: Sequence[float], n: Sequence[float]) -> str:
    return f"p ({', '.join(f'{v:+.4f}' for v in p)}) n ({', '.join(f'{v:+.4f}' for v in n)})"


def replay_perception(trial: RecordedTrial, grasp: GraspFunction | None, why_not: str = "") -> list[Decision]:
    """Each frame perception looked at (a `grasp_target` or `perception_refused` event): the recorded
    target or refusal against perception run again on the recorded frame."""
    decisions = []
    for k, event in enumerate(trial.of_kind("grasp_target", "perception_refused")):
        view, attempt = event.body.get("view", 0), event.body.get("attempt", "")
        name = f"perception: view {view} frame {attempt or k + 1}"
        if event.kind == "grasp_target":
            recorded = _target_text(event.body["p_base"], event.body["n_base"])
            if event.body.get("source") == "privileged":
                decisions.append(not_replayable(name, recorded, "privileged: the simulator's geometry"))
                continue
        else:
            recorded = f"refused: {event.body.get('error', '')}"
        frame = frame_of(trial, event)
        if grasp is None or frame is None:
            why = why_not if grasp is None else "the frame is not in the bag (recorded with images = false?)"
            decisions.append(not_replayable(name, recorded, why))
            continue
        try:
            target = grasp(frame)
        except PerceptionError as err:
            decisions.append(compared(name, recorded, f"refused: {err}", event.kind == "perception_refused"))
            continue
        same = event.kind == "grasp_target" and _same_vectors(
            (*event.body["p_base"], *event.body["n_base"]), (*target.p_base, *target.n_base)
        )
        decisions.append(compared(name, recorded, _target_text(target.p_base, target.n_base), same))
    return decisions


def _same_vectors(a: Sequence[float], b: Sequence[float]) -> bool:
    return len(a) == len(b) and all(_close(float(x), float(y)) for x, y in zip(a, b, strict=True))


# ---- the policy ----------------------------------------------------------------------------------------

Sampler = Callable[[RGBDFrame], Mapping[str, Any]]  # the start frame -> the action as the bag holds it
_ACTION_FLOATS = ("grasp_offset", "params", "log_prob_types", "log_prob_params")


def _action_text(a: Mapping[str, Any]) -> str:
    types = " ".join(PrimitiveType(int(t)).name for t in a["types"])
    params = ", ".join(f"{p:+.4f}" for p in a["params"])
    offset = ", ".join(f"{g:+.4f}" for g in a["grasp_offset"])
    return f"v{a['policy_version']} types {types} params {params} g {offset}"


def replay_policy(trial: RecordedTrial, sample: Sampler | None, why_not: str = "") -> list[Decision]:
    """The sampled action against the policy sampled again on the start frame (the frame of the last
    `grasp_target` event) with the recorded seed."""
    action = trial.first("action")
    if action is None:
        return []  # a failed trial: the policy sampled nothing
    recorded = _action_text(action.body)
    start = next(reversed(trial.of_kind("grasp_target")), None)
    frame = None if start is None else frame_of(trial, start)
    if sample is None or frame is None:
        why = why_not if sample is None else "the start frame is not in the bag"
        return [not_replayable("policy: sample", recorded, why)]
    replayed = sample(frame)
    return [compared("policy: sample", recorded, _action_text(replayed), same_action(action.body, replayed))]


def same_action(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    if [int(t) for t in a["types"]] != [int(t) for t in b["types"]]:
        return False
    if int(a["policy_version"]) != int(b["policy_version"]):
        return False
    flat = [(_floats(a[k]), _floats(b[k])) for k in _ACTION_FLOATS]
    return all(_same_vectors(x, y) for x, y in flat)


def _floats(value: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in value) if isinstance(value, list | tuple) else (float(value),)


# ---- the reward ----------------------------------------------------------------------------------------

RewardFunction = Callable[[RGBDFrame], tuple[int | None, str]]  # I_f -> (value, reason)


def replay_reward(
    trial: RecordedTrial,
    replayed_trips: int | None,
    score: RewardFunction | None,
    why_not: str = "",
) -> list[Decision]:
    """The reward against the same rule and backend: -1 from "safety" when the (replayed) monitor
    tripped before I_f (`replayed_trips`, from `trips_before_reward`), 0 from the loop for a failed
    trial, else the backend on I_f (the `final_frame` event's)."""
    event = trial.first("reward")
    if event is None:
        return [not_replayable("reward", "none recorded", "the bag has no reward event (trial aborted?)")]
    value, source = event.body.get("value"), str(event.body.get("source"))
    recorded = f"{value} from {source}"
    name = "reward"
    if replayed_trips:
        return [compared(name, recorded, "-1 from safety", (value, source) == (-1, "safety"))]
    if trial.first("trial_failed") is not None:
        return [compared(name, recorded, "0 from loop", (value, source) == (0, "loop"))]
    if source == "safety":
        if replayed_trips is None:
            return [not_replayable(name, recorded, "a safety trip: the current trips could not be replayed")]
        if any(e.joint is None for e in recorded_trips(trial)):
            return [not_replayable(name, recorded, "a trip not from the currents forced it")]
        return [compared(name, recorded, "no trip: the reward source would be asked", False)]
    if source == "sim":
        return [not_replayable(name, recorded, "the sim oracle reads the simulator's state, not I_f")]
    if source in ("button", "terminal"):
        return [not_replayable(name, recorded, f"{source}: an operator's answer, not computed from I_f")]
    final = trial.first("final_frame")
    frame = None if final is None else frame_of(trial, final)
    if score is None or frame is None:
        why = why_not if score is None else "I_f is not in the bag (no final_frame event, or no images)"
        return [not_replayable(name, recorded, why)]
    replayed, reason = score(frame)
    return [compared(name, recorded, f"{replayed} from {source} ({reason})", replayed == value)]
