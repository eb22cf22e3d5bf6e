"""The `[adapt]` config table: the trial budget, seeding, the start-pose perturbation, and how far a
trial's trouble (no grasp target, no reset) is retried before the trial is recorded as failed."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from agent.loop.deploy import DeployRule
from agent.ranges import bounded, check_ranges, positive
from agent.types import Pose2D

# Which trials an update learns from: "iteration", the rollouts of the iteration just ended (the paper);
# "run", every trial of the run so far; "successes", the iteration's rollouts and every earlier trial of
# the run that earned R > 0.
UpdateBatch = Literal["iteration", "run", "successes"]
# What a policy update that went NaN or inf does to the run (`LoopConfig.on_non_finite_update`).
NonFiniteAction = Literal["skip", "stop"]
# How an object that may be open is closed after a trial (`LoopConfig.close_routine`): "scripted", the
# executor's close routine (then the operator while it reads open); "sim_reset", the simulator puts it
# back (simulation only: the harness's reset, recorded in each trial it closed).
CloseRoutine = Literal["scripted", "sim_reset"]
# How the robot reads whether the object is closed (the simulator reads its joint state): the depth on
# the closed handle's normal line against I_s's, else the reward source asked; or always asked.
ClosedCheck = Literal["depth", "ask"]

# A start (or a view) off the nominal pose by at most this much keeps the object within reach: the
# grasp aligns the base at the 0.65 m standoff from there, and the handle stays in the D435's view
# (69 degrees wide, +-0.6 rad). Issue 20: a jitter of 50 m drove the sim base 24 m.
_JITTER = "within reach of the object: a step of the base, not a new place"
_JITTER_YAW = "the handle stays in the D435's +-0.6 rad field of view"


@dataclass(frozen=True, kw_only=True)
class PerturbationConfig:
    """Bounds of the uniform random SE(2) offset from the nominal start pose before each trial."""

    max_x_m: float = bounded(0.05, 0.0, 0.3, "m", _JITTER)
    max_y_m: float = bounded(0.05, 0.0, 0.3, "m", _JITTER)
    max_yaw_rad: float = bounded(0.087, 0.0, 0.5, "rad", _JITTER_YAW)  # about 5 degrees

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True, kw_only=True)
class ViewStepConfig:
    """Fresh views when perception refuses every start frame: up to `views` times the base steps to a
    seeded uniform SE(2) offset within the bounds of the trial's start pose (never further: each step is
    from the start pose, not from the last view) and perception tries `grasp_target_attempts` frames
    there. A handle can hide behind the arm or in the door's shadow from one pose and not from the next
    (issue 19: a low drawer's handle, at 0.52 m, was behind the arm's ready pose in 8 of 40 start frames).
    `views = 0` records the trial as failed after the start pose's frames alone."""

    views: int = 2
    max_x_m: float = bounded(0.08, 0.0, 0.3, "m", _JITTER)
    max_y_m: float = bounded(0.08, 0.0, 0.3, "m", _JITTER)
    max_yaw_rad: float = bounded(0.1, 0.0, 0.5, "rad", _JITTER_YAW)

    def __post_init__(self) -> None:
        check_ranges(self)
        if self.views < 0:
            raise ValueError(f"views = {self.views}: expected >= 0")


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """The paper's protocol by default: 5 iterations of 5 rollouts, one update after each iteration."""

    iterations: int = 5
    rollouts_per_iteration: int = 5
    seed: int = 0
    perturbation: PerturbationConfig = field(default_factory=PerturbationConfig)
    frame_timeout_s: float = positive(2.0, 30.0, "s", "a camera silent this long has failed")
    # Start frames tried for a grasp target at each pose (the start pose, then each view step); each
    # refusal is noted in the trial.
    grasp_target_attempts: int = 3
    view_steps: ViewStepConfig = field(default_factory=ViewStepConfig)
    reset_attempts: int = 3
    # Resets in a row that a safety trip cut short before the arm backs off to its ready pose (the
    # executor's release) ahead of the next base motion: after a trip the hook can stay caught on the
    # handle or the arm stay out, and every base motion then trips again on joint current (issue 19:
    # the catalogue's A1, 1.09 m from its start, tripped on every return).
    reset_trips_before_arm_backoff: int = 2
    # Trials in a row that the loop could not run (no grasp target from any view, or a robot that could
    # not be made ready) before the run stops with `RunStoppedError`. Such a trial is recorded as failed
    # (reward 0, the reason in the record) and the run goes on; a trial the policy ran and that earned 0
    # is not a failed trial here. Counted over the run's records, so a resumed run counts the trials
    # before the stop, and gets one new trial before it can stop again.
    max_consecutive_failed_trials: int = 3
    # MiB free on the run folder's disk before each trial and each update (both write: a trial's record,
    # images and bag, about 5 MiB at 640 x 480 with the recorder on; a checkpoint). Below it the run stops
    # before the robot moves (`LowDiskSpaceError`, exit 2) rather than fail on ENOSPC mid-trial.
    min_free_disk_mib: float = bounded(256.0, 0.0, 1e6, "MiB", "a disk's worth; 0 turns the check off")
    close_on_success: bool = True
    # A trip can come mid-open and leave the object part open: the harness's fridge (C2) stayed wide open
    # in its hold-open zone, and the next start frames showed no closed door to grasp.
    close_after_trip: bool = True
    close_after_lost_trial: bool = True  # a trial cut off by a crash may have left the object open
    # A trial that earned no success and tripped nothing can still leave the object ajar: a drawer
    # pulled short of its success travel, a leaf turned short of open (issue 19: claim seed 111's
    # drawer, pulled out and left so, refused every later start frame and stopped the run). After such a
    # trial whose hook ended at least `ajar_hook_travel_m` from where it grasped, the loop asks whether
    # the object reads closed (sim: its joint state; robot: the reward source's "is it closed?", one
    # press of the button) and closes it when not.
    close_when_ajar: bool = True
    ajar_hook_travel_m: float = bounded(0.03, 0.0, 1.0, "m", "a hook that stayed put moved nothing")
    # On the robot, "does it read closed?" (after a trip, a miss that moved the hook, and the scripted
    # close): "depth" reads the first surface on the closed handle's normal line in a fresh frame from
    # the start pose against where I_s showed it, within `closed_check_tolerance_m`, and asks the reward
    # source (the operator's button) only where the depth shows no surface; "ask" always asks.
    # Measured in the simulator only (docs/experiments.md); UNCONFIRMED on the robot's D435.
    closed_check: ClosedCheck = "depth"
    closed_check_tolerance_m: float = bounded(
        0.02, 0.005, 0.1, "m", "above the D435's depth noise at 1 m, below an ajar leaf's travel"
    )
    close_routine: CloseRoutine = "scripted"
    # Times the operator is asked to close the object by hand (and confirm) when the scripted close left
    # it open, before the run stops (`ObjectLeftOpenError`, exit 2).
    operator_close_requests: int = 3
    # Turns in place (rad, from where I_f was seen) to look for the handle of the open object when the
    # frames from there show none: a cabinet's or fridge's leaf swung 1 rad towards the robot holds its
    # handle past the edge of the D435's view (issue 21: C2, 0.64 rad to the right).
    close_look_yaws_rad: tuple[float, ...] = bounded((-0.5, 0.5), -1.0, 1.0, "rad", "a look, not a turn away")
    # A step back first (m): a drawer pulled out 0.45 m brings its handle 0.57 m from the base, too near
    # for the D435 to see (issue 21: D1 refused every frame there).
    close_look_back_m: float = bounded(0.4, 0.0, 1.0, "m", _JITTER)
    # An open object's handle has moved from where it was closed: half the harness's smallest success
    # travel (a drawer's 0.12 m).
    close_target_min_travel_m: float = bounded(0.06, 0.0, 0.5, "m", "less than an opening that counts")
    # The close's target must be this near the height the hook held the handle at (the grasp offset's
    # z reaches 4 cm; perception's handle centre is a few cm off on a turned leaf).
    close_target_height_tolerance_m: float = bounded(
        0.08, 0.0, 0.3, "m", "a handle keeps its height as a hinged leaf or a drawer opens"
    )
    # A pull whose handle came straight out of the front (sideways travel at most this fraction of its
    # travel out, `ClosePlan.pulled_straight`) was a slide: the close finds the handle on the line it
    # travelled, in the depth (a policy's pull can run past the drawer's travel and the hook slip off,
    # so where it let go is only how far out it can be), grasps it there and pushes it back; perception
    # takes an open drawer's top edge for its handle. A leaf opened 0.2 rad already swings 0.1 sideways;
    # 0.1 separates them; 0 turns the slide's route off. On by its rule (docs/experiments.md): D closed
    # 21/21 after the expert's pulls (perception 5/21), 28/37 after `make demo`'s policies (21/37).
    close_retrace_max_lateral: float = bounded(0.1, 0.0, 0.5, "", "a fraction: tan(θ/2) of a leaf's arc")
    # When perception finds no handle on an open leaf, look for it on the arc the handle travels (the
    # circle through where it was closed and where the hook let go, `agent.trials.handle_arc`) before
    # asking the operator. On by its rule (docs/experiments.md): after the expert's openings it closed
    # A 24/24 and B 20/25 where perception alone closed 23/24 and 19/25, and nothing fewer.
    close_arc_search: bool = True
    # With the arc search: face the leaf at the arc's point and look again, square on, before grasping
    # (as after perception's own target), then the arc again from there. Off: grasp the arc's first
    # surface as seen from where I_f was taken, which on a leaf turned 1.1 rad is the face 6-13 cm short
    # of a handle that stands out of it. On by its rule (docs/experiments.md): after full pulls it closed
    # 8/12 (0/12 off), and after the expert's openings as many as before in every category.
    close_arc_face: bool = True
    # With the arc's faced look: when neither it nor the arc from the faced pose finds the handle, go back
    # to where the arc's point was seen and grasp that point. A push leaf turned away stands with its
    # face-on pose in the doorway's line, where the camera sees the frame and no handle (issue 21:
    # gen:B:1001 went to the operator in every trial). On by its rule (docs/experiments.md): after the
    # expert's openings B closed 23/25 (20/25 off) and nothing fewer; fresh push doors 8/19 (4/19); no
    # trips.
    close_arc_unfaced_fallback: bool = True
    # The version a finished run hands on (`RunSummary.deployed_version`; see agent/loop/deploy.py).
    deploy: DeployRule = "final"
    # The online batch of each update (`UpdateBatch`). Earlier trials keep a learnt direction's pull
    # through an iteration of zeros, whose update is otherwise the BC term alone and can pull a learnt
    # turn back to the demos'. They are not samples of the current policy, so the estimate is off-policy
    # and biased; the ratio clip bounds how far each update moves on them. With "run" an early trip stays
    # in every batch and keeps pushing its types down; "successes" keeps only the earlier R > 0. Measured
    # in docs/experiments.md.
    update_batch: UpdateBatch = "successes"
    # The widened search over the primitive types (issue 19): a trial whose iteration follows one in
    # which no trial earned R > 0 draws each step's type from (1 - eps) pi_phi + eps / K, so a type
    # combination BC is sure against (log pi about -0.02 on the open-world doors) is still tried and,
    # once it earns a success, has a sample to learn from. The update is unchanged (REINFORCE + alpha BC
    # on pi's own log-probabilities of the drawn actions). 0 = the paper's sampling from pi alone.
    # Measured in docs/experiments.md.
    type_exploration_floor: float = bounded(0.0, 0.0, 1.0, "", "a mixture weight: 1 draws types uniformly")
    # With it, the other direction (issue 19: a push door needs another type and a push at once): in the
    # same iterations each primitive parameter's sign is flipped with this probability once drawn, and
    # the update learns from pi's log-density at the flipped action. 0: never. Measured in
    # docs/experiments.md.
    sign_flip_probability: float = bounded(0.0, 0.0, 0.5, "", "above 0.5 the flip is the policy's direction")
    # In the same iterations, a parameter drawn with the step, type and sign of a primitive that a
    # safety trip cut short in the iteration before (a lever turned against its stop) is flipped with
    # this probability instead. 0: as any other. 0.8 passed its rule in the open-world protocol
    # (docs/experiments.md); the catalogue's default keeps 0.
    tripped_sign_flip_probability: float = bounded(0.0, 0.0, 1.0, "", "a probability")
    # In the same iterations, the grasp offset's lateral component (door frame y) negated with this
    # probability, so the hook also tries the handle's other end: a lever is turned at its hub, which
    # lies on the side the lever does not point to, and demos of levers pointing one way put the hook
    # on the wrong end of one pointing the other. 0: never. Measured in docs/experiments.md.
    grasp_lateral_flip_probability: float = bounded(0.0, 0.0, 0.5, "", "above 0.5 the flip is likelier")
    # In the same iterations, a step whose drawn type is the one a safety trip cut short at that step in
    # the iteration before is drawn again from the other types with this probability (a cabinet that
    # BC reads as a lever door trips on every unlock, and the sign flips cannot change the type).
    # 0: never. Measured in docs/experiments.md.
    tripped_type_avoid_probability: float = bounded(0.0, 0.0, 1.0, "", "a probability")
    # A policy update whose loss, gradients or weights went NaN or inf is always refused: no version
    # is written and the previous one stays current. "skip": the update record says it was refused
    # (and why), the next iteration samples the previous version, and the run goes on. "stop": the run
    # stops (exit 2: rerunning the same update gives the same result); a resume after the settings are
    # changed redoes the update before the robot moves.
    on_non_finite_update: NonFiniteAction = "skip"

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.rollouts_per_iteration < 1:
            raise ValueError("iterations and rollouts_per_iteration must be >= 1")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed = {self.seed!r}: expected an integer in [0, 2**63)")
        check_ranges(self)
        names = ("reset_attempts", "grasp_target_attempts", "reset_trips_before_arm_backoff")
        for name in (*names, "max_consecutive_failed_trials", "operator_close_requests"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)}: expected >= 1")
        if self.deploy not in get_args(DeployRule):
            raise ValueError(f"deploy = {self.deploy!r}: expected one of {get_args(DeployRule)}")
        if self.update_batch not in get_args(UpdateBatch):
            raise ValueError(f"update_batch = {self.update_batch!r}: expected one of {get_args(UpdateBatch)}")
        if self.closed_check not in get_args(ClosedCheck):
            raise ValueError(f"closed_check = {self.closed_check!r}: expected one of {get_args(ClosedCheck)}")
        if self.close_routine not in get_args(CloseRoutine):
            raise ValueError(
                f"close_routine = {self.close_routine!r}: expected one of {get_args(CloseRoutine)}"
            )
        if self.on_non_finite_update not in get_args(NonFiniteAction):
            raise ValueError(
                f"on_non_finite_update = {self.on_non_finite_update!r}: expected one of "
                f"{get_args(NonFiniteAction)}"
            )


def start_pose_for(trial_index: int, nominal: Pose2D, seed: int, bounds: PerturbationConfig) -> Pose2D:
    """The start pose of a trial: trial 0 at the nominal pose, every later one at nominal ⊕ δ with δ
    uniform in the bounds. Seeded by (seed, trial index), so a resumed run draws the same poses."""
    if trial_index == 0:
        return nominal
    rng = np.random.default_rng([seed, trial_index, 0x5E2])
    dx, dy, dyaw = rng.uniform(-1.0, 1.0, 3) * (bounds.max_x_m, bounds.max_y_m, bounds.max_yaw_rad)
    return nominal.compose(Pose2D(float(dx), float(dy), float(dyaw)))


def view_pose_for(start: Pose2D, trial_index: int, view: int, seed: int, bounds: ViewStepConfig) -> Pose2D:
    """Where view `view` (1-based) of trial `trial_index` looks from: start ⊕ δ, δ uniform in the
    bounds, seeded by (seed, trial, view) so a rerun of the trial looks from the same places."""
    rng = np.random.default_rng([seed, trial_index, view, 0x71E])
    dx, dy, dyaw = rng.uniform(-1.0, 1.0, 3) * (bounds.max_x_m, bounds.max_y_m, bounds.max_yaw_rad)
    return start.compose(Pose2D(float(dx), float(dy), float(dyaw)))


def policy_rng(seed: int, trial_index: int) -> np.random.Generator:
    """The generator the policy samples trial `trial_index` with (same draw after a resume)."""
    return np.random.default_rng([seed, trial_index, 0xAC7])
