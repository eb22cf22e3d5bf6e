"""A scripted operator for teleoperated demonstrations: the presses a competent person would make to
give the expert's action (harness.expert) on the gamepad, as a recorded input-event stream.

The stream is fixed before the robot moves (it does not look at the simulation): g and each c_i are
reached in the recorder's own steps from its starting values, so the demonstration is the expert's
action rounded to one step. `redo_step` adds one mistake the operator sees in the preview and takes
back: step k (0 = the grasp) first previewed short of its value, then redone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agent.config import AgentConfig
from agent.primitives import PrimitiveConfig
from agent.rewards.button import EventReader, InputEvent
from agent.robot import Robot
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import Command, events_for
from agent.teleop.input import RecordedEvents
from agent.teleop.session import FIRST_TYPE, TYPE_ORDER, DemoAttempt, DemoRecorder
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from harness.catalogue import get_object
from harness.expert import expert_action

_AXIS = ((Command.DEEPER, Command.SHALLOWER), (Command.LEFT, Command.RIGHT), (Command.UP, Command.DOWN))


def _presses(up: Command, down: Command, delta: float, step: float) -> list[Command]:
    n = round(delta / step)
    return [up] * n if n > 0 else [down] * -n


def commands_for(
    action: SampledAction, teleop: TeleopConfig, *, redo_step: int | None = None, opened: bool = True
) -> list[Command]:
    """The commands that give `action`: begin, nudge g, preview, accept; per step pick the type, set c,
    preview, accept; mark. With `redo_step`, that step is first previewed at half its value and redone."""
    commands = [Command.PREVIEW]  # begin the demonstration
    step = teleop.grasp_step
    g = action.grasp_offset
    if redo_step == 0:  # the grasp first previewed with half the offset, then redone
        half = [_quantised(v / 2, step) for v in g]
        commands += [*_g_presses(half, step), Command.PREVIEW, Command.REDO]
        commands += _g_presses([v - h for v, h in zip(g, half, strict=True)], step)
    else:
        commands += _g_presses(g, step)
    commands += [Command.PREVIEW, Command.ACCEPT]
    for k, (kind, c) in enumerate(zip(action.types, action.params, strict=True), start=1):
        commands += _pick(kind)
        start = teleop.default_param(kind)
        if redo_step == k:
            short = start + (c - start) / 2
            commands += _presses(Command.UP, Command.DOWN, short - start, teleop.param_step)
            commands += [Command.PREVIEW, Command.REDO]
            start = _quantised(short - start, teleop.param_step) + start
        commands += _presses(Command.UP, Command.DOWN, c - start, teleop.param_step)
        commands += [Command.PREVIEW, Command.ACCEPT]
    commands.append(Command.OPENED if opened else Command.NOT_OPENED)
    return commands


def _g_presses(g: Sequence[float], step: float) -> list[Command]:
    return [p for axis, v in enumerate(g) for p in _presses(*_AXIS[axis], v, step)]


def _quantised(v: float, step: float) -> float:
    return round(v / step) * step


def _pick(kind: PrimitiveType) -> list[Command]:
    turn = (TYPE_ORDER.index(kind) - TYPE_ORDER.index(FIRST_TYPE)) % len(TYPE_ORDER)
    return [] if turn == 0 else [Command.RIGHT] if turn == 1 else [Command.LEFT]


def expert_demo_action(object_id: str, seed: int, primitives: PrimitiveConfig | None = None) -> SampledAction:
    """The expert's action for `object_id` under `seed` (what the scripted operator keys in)."""
    return expert_action(get_object(object_id), primitives or PrimitiveConfig(), np.random.default_rng(seed))


def scripted_operator_events(
    object_id: str,
    seed: int,
    *,
    teleop: TeleopConfig | None = None,
    primitives: PrimitiveConfig | None = None,
    redo_step: int | None = None,
) -> list[InputEvent]:
    """The recorded gamepad stream of one demonstration of `object_id` (the expert's action of `seed`)."""
    action = expert_demo_action(object_id, seed, primitives)
    return events_for(commands_for(action, teleop or TeleopConfig(), redo_step=redo_step))


def build_recorder(
    robot: Robot,
    reader: EventReader,
    out: Path,
    *,
    config: AgentConfig | None = None,
    operator: str = "scripted-operator",
    object_id: str,
) -> DemoRecorder:
    """The recorder `owmm demos record` builds, on an opened simulated robot and an opened `reader`."""
    from agent.adapters import make_grasp_targets, resetter_for_robot  # noqa: PLC0415
    from agent.cli.demos_cmd import calibration_in_force  # noqa: PLC0415

    cfg = config or AgentConfig()
    return DemoRecorder(
        robot=robot,
        reader=reader,
        grasp_targets=make_grasp_targets(robot, cfg),
        resetter=resetter_for_robot(robot, cfg.odometry),
        config=cfg.teleop,
        primitives=cfg.primitives,
        loop=cfg.adapt,
        num_primitives=cfg.policy.num_primitives,
        object_id=object_id,
        out=out,
        operator=operator,
        calibration=calibration_in_force(cfg, None),
    )


def record_scripted(
    object_id: str,
    out: Path,
    *,
    seed: int = 0,
    redo_step: int | None = None,
    config: AgentConfig | None = None,
    events: Sequence[InputEvent] | None = None,
    operator: str = "scripted-operator",
) -> list[DemoAttempt]:
    """One session on the simulated robot of `object_id` (world `seed`) driven by the scripted
    operator's stream (or `events`): the same recorder and robot backend `owmm demos record` uses."""
    from harness.experiments.simrobot import open_practice_robot  # noqa: PLC0415

    cfg = config or AgentConfig()
    stream = (
        list(events)
        if events is not None
        else scripted_operator_events(
            object_id, seed, teleop=cfg.teleop, primitives=cfg.primitives, redo_step=redo_step
        )
    )
    reader = RecordedEvents(stream)
    with open_practice_robot(object_id, seed) as robot, reader:
        recorder = build_recorder(robot, reader, out, config=cfg, operator=operator, object_id=object_id)
        return recorder.record(1)
