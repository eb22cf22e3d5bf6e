"""The scripted expert and the trial runner: solve an object from its privileged parameters.

The expert reads the object's true geometry and mechanics (turn direction, unlatch angle, opening
direction, closer zone) and picks primitive-space actions with noise; the primitives then execute
them through the device interfaces like any policy's. Types per category (N = 2):
A: (UNLOCK, OPEN), B: (ROTATE, OPEN), C and D: (OPEN, OPEN), where C and D's first OPEN opens the
object wide and the second is a short follow-through pull.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.trials.record import SampledAction
from agent.types import GraspTarget, PrimitiveType
from harness.backend import open_sim_robot, world_of
from harness.catalogue import get_object
from harness.objects import ObjectSpec

EXPERT_TYPES = {
    "A": (PrimitiveType.UNLOCK, PrimitiveType.OPEN),
    "B": (PrimitiveType.ROTATE, PrimitiveType.OPEN),
    "C": (PrimitiveType.OPEN, PrimitiveType.OPEN),
    "D": (PrimitiveType.OPEN, PrimitiveType.OPEN),
}


def _clip(v: float) -> float:
    return max(-1.0, min(1.0, v))


# How wide the expert opens a handle-less door or a drawer (rad or m), as a person does: wide open,
# not just past the success threshold. Its pulls are then large, so a policy cloned from it samples
# the pull's sign right most of the time (its exploration noise is wide around small means).
WIDE_OPEN_RAD = 0.9
WIDE_OPEN_M = 0.3
# The second OPEN of C and D: a short follow-through pull (parameter magnitude) after the wide pull.
FOLLOW_THROUGH = 0.15


def required_open(spec: ObjectSpec) -> float:
    """Opening (rad or m) the expert needs: past the success threshold and any closer zone."""
    return max(spec.success_threshold, spec.closer_zone) + (0.04 if spec.prismatic else 0.15)


def aimed_open(spec: ObjectSpec) -> float:
    """Opening the expert aims for: wide open for C and D, just what is needed behind a latch (A, B)."""
    if spec.category in ("C", "D"):
        return max(required_open(spec), WIDE_OPEN_M if spec.prismatic else WIDE_OPEN_RAD)
    return required_open(spec)


def expert_action(
    spec: ObjectSpec,
    config: PrimitiveConfig,
    rng: np.random.Generator,
    noise: float = 1.0,
    *,
    wide_open: bool = True,
) -> SampledAction:
    """The expert's action for `spec`; `noise` scales its randomness (0 = deterministic). With
    `wide_open=False` its pull aims at `required_open` instead of `aimed_open` (a diagnostic: the
    demos and every published figure use the wide pull)."""
    types = EXPERT_TYPES[spec.category]
    nominal = np.asarray(spec.nominal_grasp_point())
    best = np.asarray(spec.best_grasp_point())
    scale = np.asarray(config.grasp_offset_scale)
    # Door frame: x into the door (= object x), y left (= object y), z up.
    g = (best - nominal) / np.where(scale > 0, scale, 1.0)
    g = g + rng.normal(0.0, 0.04 * noise, 3)
    params: list[float] = []
    for kind in types:
        if kind is PrimitiveType.UNLOCK or kind is PrimitiveType.ROTATE:
            rate = config.unlock_max_yaw_rate if kind is PrimitiveType.UNLOCK else config.rotate_max_yaw_rate
            hold = config.unlock_duration_s if kind is PrimitiveType.UNLOCK else config.rotate_duration_s
            need = (spec.unlatch_angle + 0.12) / (rate * hold)
            magnitude = min(1.0, need + abs(rng.normal(0.0, 0.06 * noise)) + 0.05)
            params.append(magnitude if spec.turn == "cw" else -magnitude)
        elif params and types[0] is PrimitiveType.OPEN:  # C, D: the wide pull is done; follow through
            magnitude = FOLLOW_THROUGH + abs(rng.normal(0.0, 0.05 * noise))
            params.append(-magnitude if spec.opens == "pull" else magnitude)
        else:  # the one pull (A, B after the handle; C, D first) that opens the object
            radius = 1.0 if spec.prismatic else abs(spec.handle_y - spec.hinge_y)
            target = aimed_open(spec) if wide_open else required_open(spec)
            distance = target if spec.prismatic else radius * math.sin(min(target, 1.2))
            need = distance / (config.open_max_speed * config.open_duration_s)
            magnitude = min(1.0, need * 1.15 + abs(rng.normal(0.0, 0.05 * noise)))
            params.append(-magnitude if spec.opens == "pull" else magnitude)
    return SampledAction(
        types=types,
        grasp_offset=tuple(_clip(float(v)) for v in g),  # type: ignore[arg-type]
        params=tuple(_clip(v) for v in params),
        log_prob_types=0.0,
        log_prob_params=0.0,
        policy_version=0,
    )


@dataclass(frozen=True, kw_only=True)
class TrialOutcome:
    success: bool
    opening: float  # hinge angle (rad) or travel (m) at the end
    safety_event: SafetyEvent | None
    sim_time_s: float


def run_trial(
    robot: Robot,
    action: SampledAction,
    *,
    executor: PrimitiveExecutor | None = None,
    target: GraspTarget | None = None,
    settle_s: float = 0.5,
) -> TrialOutcome:
    """Execute `action` on an opened simulated robot, release, let the object settle, read success."""
    if robot.sim is None:
        raise TypeError("run_trial needs a simulated robot")
    ex = executor or PrimitiveExecutor()
    start = robot.clock.now_s()
    tgt = target or robot.sim.privileged_grasp_target()
    result = ex.execute(robot, action, tgt)
    if robot.safety.tripped:
        robot.safety.reset()
    ex.release(robot)
    robot.clock.sleep(settle_s)
    opening = world_of(robot).opening()
    return TrialOutcome(
        success=robot.sim.object_success() and result.safety_event is None,
        opening=opening,
        safety_event=result.safety_event,
        sim_time_s=robot.clock.now_s() - start,
    )


def expert_outcome(object_id: str, seed: int, config: PrimitiveConfig | None = None) -> TrialOutcome:
    """One expert trial on a fresh world for catalogue object `object_id`."""
    cfg = config or PrimitiveConfig()
    with open_sim_robot(object_id=object_id, seed=seed) as robot:
        action = expert_action(get_object(object_id), cfg, np.random.default_rng(seed))
        return run_trial(robot, action, executor=PrimitiveExecutor(cfg))
