"""What one adaptation trial was: the sampled action, the images, the reward and where it came from,
the safety events, the reset's pose error, timings and the policy version (system.md, Trials)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple, get_args

import numpy as np
import numpy.typing as npt

from agent.errors import DataError
from agent.safety import SafetyEvent
from agent.types import GraspTarget, Pose2D, PrimitiveType


def _unit(v: float) -> bool:
    return math.isfinite(v) and -1.0 <= v <= 1.0


@dataclass(frozen=True, kw_only=True)
class SampledAction:
    """One draw from the policy given I_s, in its normalised space (every component in [-1, 1]).

    `log_prob_types` is log pi_phi(C_1..N | I_s), a log-probability (<= 0); `log_prob_params` is
    log pi_theta(g, c_1..N | C, I_s), the log of a *density*, which is positive wherever the density
    exceeds 1 (a confident Gaussian), so only finiteness is required of it.
    """

    types: tuple[PrimitiveType, ...]
    grasp_offset: tuple[float, float, float]
    params: tuple[float, ...]
    log_prob_types: float
    log_prob_params: float
    policy_version: int

    def __post_init__(self) -> None:
        if not self.types or not all(isinstance(t, PrimitiveType) for t in self.types):
            raise DataError(f"action: types must be one or more PrimitiveType, got {self.types!r}")
        if len(self.params) != len(self.types) or not all(_unit(v) for v in self.params):
            raise DataError(
                f"action: params must be {len(self.types)} numbers in [-1, 1], got {self.params!r}"
            )
        if len(self.grasp_offset) != 3 or not all(_unit(v) for v in self.grasp_offset):
            raise DataError(f"action: grasp_offset must be 3 numbers in [-1, 1], got {self.grasp_offset!r}")
        if not (math.isfinite(self.log_prob_types) and self.log_prob_types <= 1e-9):
            raise DataError(f"action: log_prob_types = {self.log_prob_types!r} is not a log-probability")
        if not math.isfinite(self.log_prob_params):
            raise DataError(f"action: log_prob_params = {self.log_prob_params!r} is not a finite log-density")


@dataclass(frozen=True, kw_only=True)
class ResetReport:
    """Where a reset was asked to go, where it ended, and how sure the pose source is.

    `error` is `reached` expressed in `goal`'s frame; `covariance` the 3 x 3 pose covariance of
    (x, y, yaw) in m², rad² row-major, or () when the source gives none.
    """

    goal: Pose2D
    reached: Pose2D
    covariance: tuple[float, ...] = ()
    ok: bool = True
    detail: str = ""

    def __post_init__(self) -> None:
        if self.covariance and len(self.covariance) != 9:
            raise DataError(f"reset: covariance must have 9 entries (3 x 3), got {len(self.covariance)}")

    @property
    def error(self) -> Pose2D:
        return self.reached.relative_to(self.goal)


@dataclass(frozen=True, kw_only=True)
class ClosePlan:
    """What the robot knows, after an execution, to close the object again (the scripted close).

    `hook_closed` is where the hook held the handle when it grasped, while the object was still
    closed: x, y in the resetter's frame (the fused odometry, which resets drive in), z above the floor
    plane of the base frame, in m. `grasp_offset` is the grasp offset g that held it. Bringing the
    handle back to `hook_closed` closes the object, whatever path it took to where it is now.
    `view_distance` is how far the base stood from the handle when it saw it at the start (m,
    horizontal): where it looks again from, facing the open leaf.

    The rest says which way the handle went, for a slide's close (`pulled_straight`), each None in
    records from before it and when the execution did not get there: `handle_closed`, the handle point
    seen at the start, and `handle_normal`, the front's unit normal towards the robot (x, y), both in
    the resetter's frame; `hook_released`, where the hook was, still on the handle, when the last
    primitive ended; `hook_path`, where it was every cm or so while the base swung the leaf (the
    OPEN primitives; empty in records from before it), for a leaf's arc (`agent.trials.handle_arc`).
    `closed_front_m` is where I_s, with the object closed, showed the first surface on the handle's
    normal line h(s) = handle_closed + s n (s in m, out towards the robot): the depth's reference for
    reading the object closed again (`[adapt] closed_check = "depth"`).
    """

    hook_closed: tuple[float, float, float]
    grasp_offset: tuple[float, float, float]
    view_distance: float = 1.0
    handle_closed: tuple[float, float, float] | None = None
    handle_normal: tuple[float, float] | None = None
    hook_released: tuple[float, float, float] | None = None
    hook_path: tuple[tuple[float, float, float], ...] = ()
    closed_front_m: float | None = None

    def __post_init__(self) -> None:
        if len(self.hook_closed) != 3 or not all(math.isfinite(v) for v in self.hook_closed):
            raise DataError(f"close plan: hook_closed must be 3 finite numbers, got {self.hook_closed!r}")
        if not (math.isfinite(self.view_distance) and self.view_distance > 0.0):
            raise DataError(
                f"close plan: view_distance must be a positive distance, got {self.view_distance!r}"
            )
        if len(self.grasp_offset) != 3 or not all(_unit(v) for v in self.grasp_offset):
            raise DataError(
                f"close plan: grasp_offset must be 3 numbers in [-1, 1], got {self.grasp_offset!r}"
            )
        for name, size in (("handle_closed", 3), ("handle_normal", 2), ("hook_released", 3)):
            value = getattr(self, name)
            if value is not None and (len(value) != size or not all(math.isfinite(v) for v in value)):
                raise DataError(f"close plan: {name} must be {size} finite numbers or absent, got {value!r}")
        if not all(len(p) == 3 and all(math.isfinite(v) for v in p) for p in self.hook_path):
            raise DataError("close plan: hook_path must hold points of 3 finite numbers")
        if self.closed_front_m is not None and not math.isfinite(self.closed_front_m):
            raise DataError(f"close plan: closed_front_m must be finite or absent, got {self.closed_front_m}")
        if self.handle_normal is not None and abs(math.hypot(*self.handle_normal) - 1.0) > 1e-6:
            raise DataError(f"close plan: handle_normal must be a unit vector, got {self.handle_normal!r}")

    def hook_closed_seen_from(self, base: Pose2D) -> tuple[float, float, float]:
        """`hook_closed` in the base frame of a base standing at `base` (a pose in the resetter's frame)."""
        return base.inverse().apply(self.hook_closed)

    def pulled_straight(self, max_lateral_ratio: float, min_travel_m: float) -> bool:
        """Whether the handle came straight out of the front, as a drawer's slides (or a sliding door's)
        take it: from where the hook held it closed to where it let go it travelled at least
        `min_travel_m` along the front's normal and at most `max_lateral_ratio` of that along the
        front. A leaf's handle swings on an arc: after turning θ, its sideways travel is tan(θ/2) of
        its travel out (0.25 at 0.5 rad)."""
        if self.hook_released is None or self.handle_normal is None:
            return False
        dx = self.hook_released[0] - self.hook_closed[0]
        dy = self.hook_released[1] - self.hook_closed[1]
        nx, ny = self.handle_normal
        out = dx * nx + dy * ny  # s_out = Δ·n
        side = abs(dy * nx - dx * ny)  # s_side = |Δ × n|
        return abs(out) >= min_travel_m and side <= max_lateral_ratio * abs(out)

    def handle_released(self) -> tuple[float, float, float] | None:
        """Where the handle was when the hook let go: the closed handle point moved as the hook moved,
        h_released = h_closed + (k_released - k_closed), resetter frame; None when not recorded."""
        if self.hook_released is None or self.handle_closed is None:
            return None
        return (
            self.handle_closed[0] + self.hook_released[0] - self.hook_closed[0],
            self.handle_closed[1] + self.hook_released[1] - self.hook_closed[1],
            self.handle_closed[2] + self.hook_released[2] - self.hook_closed[2],
        )


# How an object that may be open was closed again: by the scripted routine, by the operator (asked
# with the reward source, after the routine failed or had nothing to go on), or by the simulator's
# reset (`[adapt] close_routine = "sim_reset"`, simulation only, off by default).
CloseMethod = Literal["scripted", "operator", "sim_reset"]


@dataclass(frozen=True, kw_only=True)
class CloseReport:
    """How a trial's close went: `method` is what closed it; `scripted_ok` whether the scripted routine
    left the object closed (None when it did not run); `detail` why it failed; the close's own safety
    trips (a trip during the close is a real trip, but not the trial's: its reward was given before);
    `operator_requests` how often the operator was asked."""

    method: CloseMethod
    scripted_ok: bool | None
    detail: str = ""
    duration_s: float = 0.0
    safety_events: tuple[SafetyEvent, ...] = ()
    operator_requests: int = 0

    def __post_init__(self) -> None:
        if self.method not in get_args(CloseMethod):
            raise DataError(f"close: method {self.method!r}: expected one of {get_args(CloseMethod)}")


class PhaseTiming(NamedTuple):
    """How long one phase of a trial took, in clock seconds."""

    phase: str
    duration_s: float


GRASP_PHASE = "grasp"  # the executor's timing of G(g); each primitive's is `step_phase(C)`


def step_phase(kind: PrimitiveType) -> str:
    """The timing name of one executed primitive M(C, c), e.g. "unlock"."""
    return kind.name.lower()


# Why the loop could not run a trial: "no_grasp_target", perception refused every frame of every view;
# "not_ready", the robot could not be made ready at the start pose (reset or localisation).
FailureKind = Literal["no_grasp_target", "not_ready"]
FAILED_REWARD_SOURCE = "loop"  # the reward source named on a failed trial: the loop set its 0 itself


@dataclass(frozen=True, kw_only=True)
class TrialFailure:
    """A trial the loop could not run: nothing was executed, the policy sampled nothing. `policy_version`
    is the version in force, which the trial would have sampled."""

    kind: FailureKind
    reason: str
    policy_version: int

    def __post_init__(self) -> None:
        if self.kind not in get_args(FailureKind):
            raise DataError(f"trial failure: kind {self.kind!r} not in {get_args(FailureKind)}")
        if not self.reason:
            raise DataError("trial failure: the reason must say what went wrong")


CORRECTION_SOURCES: tuple[str, ...] = ("console",)  # who may correct a committed reward


@dataclass(frozen=True, kw_only=True)
class RewardCorrection:
    """An operator's correction of a committed trial's reward, made before any update learnt from it:
    what the reward was (`original`, None when the source gave none), what it became, when
    (`wall_time_ns`, time.time_ns()) and from where (`source`, e.g. "console")."""

    original: int | None
    corrected: int
    wall_time_ns: int
    source: str

    def __post_init__(self) -> None:
        if self.corrected not in (-1, 0, 1):
            raise DataError(f"correction: corrected reward {self.corrected!r} not in (-1, 0, 1)")
        if self.original is not None and self.original not in (-1, 0, 1):
            raise DataError(f"correction: original reward {self.original!r} not in (-1, 0, 1)")
        if self.source not in CORRECTION_SOURCES:
            raise DataError(f"correction: source {self.source!r} not in {CORRECTION_SOURCES}")


@dataclass(frozen=True, kw_only=True)
class TrialRecord:
    """One trial. `reward` is None when the reward source gave none (the reason says why); such a trial
    is kept but no policy update learns from it. `next_start_pose` is where the following trial starts
    (the perturbed start pose), decided before this record is written.

    A failed trial (`failure` set: the loop could not run it) has no action and reward 0 from the loop
    (`FAILED_REWARD_SOURCE`): it counts as a failure in every success rate, and no update learns from it
    (there is no action to learn from). `start_rgb` is the last frame the robot saw; a grasp target only
    when perception gave one; trips while trying are in `notes`, not `safety_events` (nothing the policy
    chose tripped).
    """

    run_id: str
    iteration: int
    rollout: int
    trial_index: int
    object_id: str
    start_rgb: npt.NDArray[np.uint8]
    start_depth_m: npt.NDArray[np.float32] | None  # aligned with I_s, 0 = no depth; the update needs it
    final_rgb: npt.NDArray[np.uint8] | None
    action: SampledAction | None  # None exactly when `failure` is set
    grasp_target: GraspTarget | None
    reward: int | None
    reward_source: str
    reward_reason: str
    safety_events: tuple[SafetyEvent, ...]
    start_pose: Pose2D
    reset: ResetReport | None
    next_start_pose: Pose2D
    started_ns: int
    ended_ns: int
    wall_time_ns: int  # time.time_ns() when the trial ended, for people browsing the folder
    timings: tuple[PhaseTiming, ...] = ()
    notes: tuple[str, ...] = ()
    failure: TrialFailure | None = None
    # The trial's flight-recorder bags (rosbag2 folders, relative to the run folder when inside it; more
    # than one when the bag rotated); () when it was not recorded, and in records from before the recorder.
    # A failed trial has them too when its bag was opened (the views it tried are in it).
    bags: tuple[str, ...] = ()
    # How the object was closed after the trial (None: no close was needed); the plan it went on.
    close: CloseReport | None = None
    close_plan: ClosePlan | None = None
    # The operator's corrections of `reward`, oldest first (`reward` is the last one's `corrected`);
    # () in records never corrected, and in records from before corrections.
    corrections: tuple[RewardCorrection, ...] = ()

    def __post_init__(self) -> None:
        for name in ("iteration", "rollout", "trial_index"):
            if getattr(self, name) < 0:
                raise DataError(f"trial: {name} = {getattr(self, name)} must be >= 0")
        for name in ("start_rgb", "final_rgb"):
            img = getattr(self, name)
            if img is None and name == "final_rgb":
                continue
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise DataError(f"trial {self.trial_index}: {name} must be an H x W x 3 uint8 array")
        depth = self.start_depth_m
        if depth is not None and (
            not isinstance(depth, np.ndarray)
            or depth.dtype != np.float32
            or depth.shape != self.start_rgb.shape[:2]
        ):
            raise DataError(
                f"trial {self.trial_index}: start_depth_m must be an H x W float32 array like I_s"
            )
        if self.reward is not None and self.reward not in (-1, 0, 1):
            raise DataError(f"trial {self.trial_index}: reward {self.reward!r} not in (-1, 0, 1)")
        if self.safety_events and self.reward != -1:
            raise DataError(f"trial {self.trial_index}: a trial with a safety trip must have reward -1")
        if not self.reward_source:
            raise DataError(f"trial {self.trial_index}: reward_source must name the source")
        if (self.action is None) != (self.failure is not None):
            raise DataError(f"trial {self.trial_index}: exactly a failed trial has no action")
        if self.grasp_target is None and self.failure is None:
            raise DataError(f"trial {self.trial_index}: a trial that ran must have its grasp target")
        if self.failure is not None and (self.reward != 0 or self.safety_events):
            raise DataError(f"trial {self.trial_index}: a failed trial has reward 0 and no safety events")
        if self.corrections and self.corrections[-1].corrected != self.reward:
            raise DataError(f"trial {self.trial_index}: reward {self.reward!r} is not its last correction's")

    @property
    def policy_version(self) -> int:
        if self.action is not None:
            return self.action.policy_version
        assert self.failure is not None  # __post_init__: one of the two is set
        return self.failure.policy_version

    def with_corrected_reward(self, reward: int, *, wall_time_ns: int, source: str) -> TrialRecord:
        """This record with `reward` as its reward and the correction that made it recorded.
        `DataError` where the record cannot take it: a failed trial (the loop's 0, nothing was done), or
        a trial with a safety trip (its -1 is the safety rule's, not a judgement)."""
        if self.failure is not None:
            raise DataError(
                f"trial {self.trial_index} could not run: its reward 0 is the loop's, not a judgement"
            )
        if self.safety_events and reward != -1:
            raise DataError(f"trial {self.trial_index} had a safety trip: its reward stays -1")
        correction = RewardCorrection(
            original=self.reward, corrected=reward, wall_time_ns=wall_time_ns, source=source
        )
        return replace(self, reward=reward, corrections=(*self.corrections, correction))

    @property
    def failed(self) -> bool:
        """The loop could not run this trial (`failure` says why)."""
        return self.failure is not None

    @property
    def success(self) -> bool:
        return self.reward == 1

    @property
    def tripped_step(self) -> int | None:
        """Which step of the action a safety trip cut short: 0 the grasp, i the i-th primitive.

        Read from the executor's timings (a step is timed only when it finished). None without a trip,
        or when every step had finished (a trip in the release or the reset).
        """
        if not self.safety_events or self.action is None:
            return None
        names = {GRASP_PHASE, *(step_phase(kind) for kind in PrimitiveType)}
        finished = sum(1 for t in self.timings if t.phase in names)
        return finished if finished <= len(self.action.types) else None


class TrialSummary(NamedTuple):
    """The few fields of a trial that listings and progress need, read without the images."""

    trial_index: int
    iteration: int
    rollout: int
    object_id: str
    reward: int | None
    reward_source: str
    safety_trips: int
    policy_version: int
    types: tuple[str, ...]  # () for a failed trial
    duration_s: float
    failure: FailureKind | None = None
    close: CloseMethod | None = None  # what closed the object after the trial; None: no close needed


def success_by(
    summaries: Iterable[TrialSummary], key: Callable[[TrialSummary], int]
) -> dict[int, tuple[int, int]]:
    """key(trial) -> (successes, rewarded trials). A trial without a reward counts as neither."""
    counts: dict[int, tuple[int, int]] = {}
    for s in summaries:
        if s.reward is not None:
            wins, rewarded = counts.get(key(s), (0, 0))
            counts[key(s)] = (wins + (s.reward == 1), rewarded + 1)
    return counts


def first_success_trial(summaries: Iterable[TrialSummary]) -> int | None:
    """The 1-based number, in trial order, of the run's first trial rewarded +1; None if none was."""
    ordered = sorted(summaries, key=lambda s: s.trial_index)
    return next((i + 1 for i, s in enumerate(ordered) if s.reward == 1), None)


def success_per_iteration(summaries: Iterable[TrialSummary]) -> dict[int, tuple[int, int]]:
    """iteration -> (successes, rewarded trials)."""
    return success_by(summaries, lambda s: s.iteration)
