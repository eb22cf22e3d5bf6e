"""Typed configuration of the primitive layer (speeds, hold durations, grasp geometry), SI units."""

from __future__ import annotations

from dataclasses import dataclass

from agent.arm.interface import XARM_MAX_JOINT_SPEED, XARM_MAX_TCP_SPEED
from agent.base.interface import RANGER_MAX_ANGULAR, RANGER_MAX_LINEAR
from agent.ranges import bounded, check_ranges, positive

_BASE = "the Ranger Mini 2's ceiling (BaseLimits)"
_ARM_TCP = "the xArm's TCP speed limit (ArmLimits)"
_ARM_TURN = "the xArm's joint speed limit (ArmLimits)"
_PRIMITIVE = "a primitive of the paper lasts a few seconds"
_TIMEOUT = "an alignment or reach that takes longer has failed"
# xArm 6 reach 0.7 m from its base (UFACTORY's datasheet; not in ../shared/specs, so UNCONFIRMED here).
_REACH = "within the xArm 6's 0.7 m reach"
_GAIN = "a proportional servo refreshed every 50 ms oscillates long before 20/s"


@dataclass(frozen=True, kw_only=True)
class PrimitiveConfig:
    """Every number the primitives use. A parameter c in [-1, 1] is scaled by the matching maximum.

    `arm_mount` is the arm base frame in the mobile base frame (x, y, z in m, yaw in rad).
    `grasp_offset_scale` maps g in [-1, 1]^3 to metres in the door frame (x into the door, y along it
    to the robot's left, z up). `standoff` is the distance along the heading from the base centre to the
    grasp point once the base is aligned. Each number's physical range is in docs/config-ranges.md.
    """

    unlock_max_yaw_rate: float = positive(0.8, XARM_MAX_JOINT_SPEED, "rad/s", _ARM_TURN)
    # m/s, downward while unlocking a lever
    unlock_max_press_speed: float = bounded(0.0, 0.0, XARM_MAX_TCP_SPEED, "m/s", _ARM_TCP)
    unlock_duration_s: float = positive(1.0, 10.0, "s", _PRIMITIVE)
    rotate_max_yaw_rate: float = positive(1.0, XARM_MAX_JOINT_SPEED, "rad/s", _ARM_TURN)  # the tool's
    rotate_duration_s: float = positive(1.2, 10.0, "s", _PRIMITIVE)
    open_max_speed: float = positive(0.25, RANGER_MAX_LINEAR, "m/s", _BASE)  # of the base along its heading
    open_duration_s: float = positive(2.0, 10.0, "s", _PRIMITIVE)
    # how often a held command is refreshed: within the Ranger driver's default 0.2 s hold_time
    control_period_s: float = positive(0.05, 0.2, "s", "a held command is refreshed within a hold_time")
    grasp_offset_scale: tuple[float, float, float] = bounded(
        (0.03, 0.08, 0.04), 0.0, 0.2, "m", "a refinement around the detected handle, not a new target"
    )
    standoff: float = positive(0.65, 0.9, "m", "the arm's 0.2 m mount plus its 0.7 m reach")
    pregrasp_distance: float = bounded(0.08, 0.0, 0.3, "m", _REACH)  # before the handle along the approach
    arm_mount: tuple[float, float, float, float] = (0.20, 0.0, 0.55, 0.0)
    base_speed: float = positive(0.3, RANGER_MAX_LINEAR, "m/s", _BASE)  # while aligning
    base_turn_rate: float = positive(0.6, RANGER_MAX_ANGULAR, "rad/s", _BASE)  # while aligning
    base_gain: float = positive(2.0, 20.0, "1/s", _GAIN)  # proportional gain of the alignment servo
    base_tolerance: float = positive(0.01, 0.1, "m", "the hook's clearance on a handle")  # and rad
    base_timeout_s: float = positive(5.0, 60.0, "s", _TIMEOUT)
    # The scripted close's alignment to an open leaf (turned by up to its opening, about 1 rad) and its
    # drive back: a turn of 1 rad alone takes the servo 3-4 s.
    close_base_timeout_s: float = positive(15.0, 60.0, "s", _TIMEOUT)
    # The slide's re-grasp in the close (a target found on its line, `RETRACE_SOURCE`) takes the hook at
    # least this deep (the grasp offset's normalised g_x; -1: the trial's own g), and drives the hook as
    # much further in, so the handle still comes back to where it was closed: the line's hit lies 1-1.5
    # cm in front of perception's handle point, and a policy's g_x of -0.5 to -0.7 took the hook 4 cm in
    # front of the bar, where it did not catch it (issue 21). 0.5 by its rule (docs/experiments.md): D
    # closed by script 76/84 after the policies' openings at fresh seeds, where the trial's g closed 72/84.
    close_slide_min_depth: float = bounded(0.5, -1.0, 1.0, "", "a grasp offset's normalised g_x")
    # A leaf's drive back in the close goes round the hinge fitted to the trial's hook path
    # (`agent.trials.handle_arc`) in straight chords of at most this angle, where one straight line
    # to where the hook held the closed handle strays from the arc by r (1 - cos(phi / 2)): 12 cm for
    # a 0.58 m leaf opened 1.3 rad, which the hook's play cannot take up (issue 21: gen:C:2021 tripped
    # joint 5). 0: one straight line, as a slide's. 0.6 by its rule (docs/experiments.md): after the
    # expert's openings every category closed as before with no trips, on 20 objects and 8 fresh ones.
    close_leaf_chord_rad: float = bounded(0.6, 0.0, 1.6, "rad", "a leaf's whole opening is one chord")
    arm_speed: float = positive(0.2, XARM_MAX_TCP_SPEED, "m/s", _ARM_TCP)  # while reaching
    arm_turn_rate: float = positive(1.0, XARM_MAX_JOINT_SPEED, "rad/s", _ARM_TURN)  # while reaching
    arm_gain: float = positive(4.0, 20.0, "1/s", _GAIN)
    # m (and 0.01 rad) at which a reach is done
    arm_tolerance: float = positive(0.003, 0.05, "m", "the hook's clearance on a handle")
    arm_timeout_s: float = positive(4.0, 60.0, "s", _TIMEOUT)
    grasp_settle_s: float = bounded(0.2, 0.0, 5.0, "s", "a pause, not a wait")
    # m backed off along the approach after opening the hook
    retract_distance: float = bounded(0.12, 0.0, 0.5, "m", _REACH)
    # hook in the arm frame after release
    ready_position: tuple[float, float, float] = bounded((0.47, 0.0, 0.35), -0.7, 0.7, "m", _REACH)
    # Hook in the arm frame while I_s is taken (`look`); None: at the ready pose. At the ready pose the
    # hook stands between the D435 and a handle below about 0.75 m. Low at the base's right (the
    # harness's value, (0.2, -0.3, 0.05)) it leaves the view: bench_sim_grasp, docs/experiments.md.
    # UNCONFIRMED on the robot: clear it against the Ranger's deck and mast before use.
    look_position: tuple[float, float, float] | None = bounded(None, -0.7, 0.7, "m", _REACH)
    # Hook in the arm frame for one more view from the same base pose when perception refused every
    # start frame with the hook where `look` left it (`look_aside`), before the base steps for fresh
    # views; None: no such view. Perception's frame only: the policy's I_s stays the start pose's, the
    # hook where BC's demonstrations had it. UNCONFIRMED on the robot, as `look_position`.
    refusal_look_position: tuple[float, float, float] | None = bounded(None, -0.7, 0.7, "m", _REACH)

    def __post_init__(self) -> None:
        check_ranges(self)
        if len(self.grasp_offset_scale) != 3:
            raise ValueError(f"grasp_offset_scale = {self.grasp_offset_scale!r}: expected 3 numbers >= 0")
