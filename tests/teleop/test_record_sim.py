"""Teleoperated demonstrations on the simulated robot, driven by recorded gamepad streams: what reaches
the episode folder, what is kept out, and that the robot and the object are put back after each."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from agent.episodes import load_episodes
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import Command, events_for
from agent.teleop.input import RecordedEvents
from agent.teleop.session import ATTEMPTS, DemoAttempt
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from harness.backend import open_sim_robot
from harness.experiments.simrobot import open_practice_robot
from harness.expert import run_trial
from harness.teleop import build_recorder, commands_for, expert_demo_action

pytestmark = pytest.mark.sim


def _session(object_id: str, commands: list[Command], out: Path) -> tuple[list[DemoAttempt], bool]:
    """Record from `commands` on a fresh world (seed 0); the attempts and whether the object reads
    closed once the session is over."""
    reader = RecordedEvents(events_for(commands))
    with open_practice_robot(object_id, 0) as robot, reader:
        attempts = build_recorder(robot, reader, out, object_id=object_id, operator="tester").record(1)
        assert robot.sim is not None
        return attempts, robot.sim.object_closed()


def _attempt_files(out: Path) -> list[dict[str, object]]:
    return [json.loads(p.read_text()) for p in sorted((out / ATTEMPTS).glob("*.json"))]


def test_a_scripted_stream_records_one_episode_of_the_keyed_in_action(tmp_path: Path) -> None:
    action = expert_demo_action("train-C1", 0)
    attempts, closed = _session("train-C1", commands_for(action, TeleopConfig()), tmp_path)
    (episode,) = load_episodes(tmp_path)
    assert [a.outcome for a in attempts] == ["saved"]
    assert episode.source == "teleop"
    assert (episode.object_id, episode.operator, episode.success) == ("train-C1", "tester", True)
    assert episode.types == (PrimitiveType.OPEN, PrimitiveType.OPEN)
    # the expert's action to one step (0.05) of the recorder, as keyed in
    assert all(
        abs(a - b) <= 0.025 + 1e-9 for a, b in zip(episode.grasp_offset, action.grasp_offset, strict=True)
    )
    assert all(abs(a - b) <= 0.025 + 1e-9 for a, b in zip(episode.params, action.params, strict=True))
    assert episode.image_rgb.shape == (128, 128, 3)
    assert episode.image_depth_m is not None
    assert dict(episode.calibration)["grasp_offset_scale_m"] == "[0.03, 0.08, 0.04]"
    assert dict(episode.extra)["sim_opened"] == "true"  # the simulator agrees with the operator
    assert closed, "the object was closed again after the demonstration"
    (record,) = _attempt_files(tmp_path)
    assert (record["outcome"], record["clock"], record["redos"]) == ("saved", "simulated", 0)


def test_a_safety_trip_ends_the_demonstration_and_keeps_it_out(tmp_path: Path) -> None:
    action = expert_demo_action("train-A2", 0)
    wrong = dataclasses.replace(
        action, params=(-action.params[0], action.params[1])
    )  # the lever the wrong way
    commands = commands_for(wrong, TeleopConfig())
    previews = [k for k, c in enumerate(commands) if c is Command.PREVIEW]
    # the operator's presses up to the lever's preview, which trips: nothing after it is pressed
    attempts, closed = _session("train-A2", commands[: previews[2] + 1], tmp_path)
    assert [a.outcome for a in attempts] == ["tripped"]
    assert attempts[0].safety is not None
    assert attempts[0].types == ()  # the tripped step was never accepted
    assert load_episodes(tmp_path) == []
    (record,) = _attempt_files(tmp_path)
    assert record["outcome"] == "tripped"
    assert closed


def test_a_demonstration_marked_not_opened_writes_no_episode(tmp_path: Path) -> None:
    commands = commands_for(expert_demo_action("train-B1", 0), TeleopConfig(), opened=False)
    attempts, _ = _session("train-B1", commands, tmp_path)
    assert [a.outcome for a in attempts] == ["not_opened"]
    assert load_episodes(tmp_path) == []


def test_a_stream_that_ends_mid_demonstration_abandons_it(tmp_path: Path) -> None:
    commands = commands_for(expert_demo_action("train-D1", 0), TeleopConfig())
    cut = commands.index(Command.ACCEPT) + 3  # the grasp accepted, the first step being set
    attempts, closed = _session("train-D1", commands[:cut], tmp_path)
    assert [a.outcome for a in attempts] == ["abandoned"]
    assert load_episodes(tmp_path) == []
    assert closed


def test_a_redone_primitive_is_replayed_and_only_its_final_value_is_kept(tmp_path: Path) -> None:
    action = expert_demo_action("train-C2", 0)
    attempts, closed = _session("train-C2", commands_for(action, TeleopConfig(), redo_step=1), tmp_path)
    (episode,) = load_episodes(tmp_path)
    assert (attempts[0].outcome, attempts[0].redos, attempts[0].previews) == ("saved", 1, 4)
    assert abs(episode.params[0] - action.params[0]) <= 0.025 + 1e-9
    assert dict(episode.extra)["sim_opened"] == "true"
    assert closed


def test_a_demonstration_previewed_at_half_speed_opens_the_object_at_full_speed(tmp_path: Path) -> None:
    # The lever (A): a preview holds half the turn rate twice as long; the trial's full speed turns as far.
    _session("train-A1", commands_for(expert_demo_action("train-A1", 0), TeleopConfig()), tmp_path)
    (episode,) = load_episodes(tmp_path)
    action = SampledAction(
        types=episode.types,
        grasp_offset=episode.grasp_offset,
        params=episode.params,
        log_prob_types=0.0,
        log_prob_params=0.0,
        policy_version=0,
    )
    with open_sim_robot(object_id="train-A1", seed=0) as robot:
        outcome = run_trial(robot, action)
    assert outcome.success
    assert outcome.safety_event is None
