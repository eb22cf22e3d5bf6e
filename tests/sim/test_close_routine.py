"""The scripted close in the simulator: the expert opens, the agent's own trial function closes, and the
joint state (not the routine's word) says whether the object is closed again."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from agent.config import AgentConfig, load_config
from agent.loop import LoopConfig
from agent.primitives import PrimitiveConfig, PrimitiveExecutor
from agent.trials.record import ClosePlan, SampledAction
from agent.types import RETRACE_SOURCE, GraspTarget, PrimitiveType
from harness.experiments.closes import close_after_expert

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("object_id", ["A1", "B2", "C1", "D2", "gen:A:1001", "gen:D:1002"])
def test_the_scripted_close_shuts_what_the_expert_opened(object_id: str) -> None:
    trial = close_after_expert(object_id, seed=0, config=AgentConfig())  # privileged grasp targets
    assert trial.reward == 1, trial
    assert trial.opening > 0.1, trial
    assert (trial.method, trial.close_trips) == ("scripted", 0), trial
    assert trial.closed_after, trial


def test_the_close_finds_the_open_handle_by_perception() -> None:
    config = load_config(ROOT / "harness/experiments/perception.toml")
    trial = close_after_expert("A1", seed=1, config=config)
    assert trial.reward == 1, trial
    assert (trial.method, trial.closed_after) == ("scripted", True), trial


def test_sim_reset_puts_the_object_back_without_the_routine() -> None:
    config = AgentConfig(adapt=LoopConfig(close_routine="sim_reset"))
    trial = close_after_expert("C1", seed=0, config=config)
    assert (trial.reward, trial.method, trial.closed_after) == (1, "sim_reset", True), trial


def _shallow_expert(monkeypatch: pytest.MonkeyPatch, g_x: float) -> None:
    """The expert's action with the grasp offset's depth g_x set, as a policy can learn it."""
    from harness.experiments import closes

    real = closes.expert_action

    def shallow(*args: object, **kwargs: object) -> SampledAction:
        action = real(*args, **kwargs)  # type: ignore[arg-type]
        _, g_y, g_z = action.grasp_offset
        return dataclasses.replace(action, grasp_offset=(g_x, g_y, g_z))

    monkeypatch.setattr(closes, "expert_action", shallow)


def test_a_slides_re_grasp_goes_at_least_close_slide_min_depth_in_and_the_drawer_still_shuts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A policy's g_x of -0.7 held the bar at the start; the close's re-grasp on the line's hit (1-1.5
    # cm in front of perception's point) takes the hook at g_x 0.5 instead and drives it as much
    # further in, so the drawer reads closed by its joint state. With -1 (the trial's own g) this close
    # runs to its end and the drawer reads open.
    _shallow_expert(monkeypatch, -0.7)
    config = load_config(ROOT / "harness/experiments/perception.toml")
    deep = dataclasses.replace(
        config, primitives=dataclasses.replace(config.primitives, close_slide_min_depth=0.5)
    )
    trial = close_after_expert("D1", seed=1, config=deep)
    assert trial.reward == 1, trial
    assert trial.opening > 0.3, trial
    assert (trial.method, trial.close_trips, trial.closed_after) == ("scripted", 0, True), trial


def test_a_leaf_the_hook_slipped_off_is_found_on_the_arc_its_held_path_fits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A policy's pull on C2 (a 0.58 m fridge door, from `make demo`'s run): the hook slips off the
    # handle near 0.9 rad and goes on straight with the base, and the leaf swings on to 1.15 rad, side
    # on to the camera, so perception sees no handle. The circle through where the hook ended is 0.84
    # m wide and holds nothing; the one fitted to the part of the path that held finds the handle.
    from harness.experiments import closes

    pull = SampledAction(
        types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
        grasp_offset=(0.6, -0.37, 0.33),
        params=(-1.0, -0.04),
        log_prob_types=0.0,
        log_prob_params=0.0,
        policy_version=0,
    )
    monkeypatch.setattr(closes, "expert_action", lambda *_args, **_kwargs: pull)
    trial = close_after_expert("C2", seed=2, config=load_config(ROOT / "harness/experiments/perception.toml"))
    assert trial.reward == 1, trial
    assert trial.opening > 1.0, trial
    assert (trial.method, trial.close_trips, trial.closed_after) == ("scripted", 0, True), trial


def test_the_close_offset_is_the_trials_own_but_on_a_slides_line_target() -> None:
    executor = PrimitiveExecutor(PrimitiveConfig(close_slide_min_depth=0.5))
    plan = ClosePlan(
        hook_closed=(1.0, 0.0, 0.8),
        grasp_offset=(-0.7, 0.2, 0.1),
        handle_closed=(1.0, 0.0, 0.8),
        handle_normal=(-1.0, 0.0),
    )
    line = GraspTarget((0.6, 0.0, 0.8), (-1.0, 0.0, 0.0), RETRACE_SOURCE)
    offset, deeper = executor._close_offset(plan, line)
    assert offset == (0.5, 0.2, 0.1)
    # d n: 1.2 units of g_x deeper, along the closed front's normal (-1, 0)
    assert deeper == pytest.approx((-1.2 * executor.config.grasp_offset_scale[0], 0.0))
    same = (plan.grasp_offset, (0.0, 0.0))
    seen = line._replace(source="perception")
    assert executor._close_offset(plan, seen) == same  # a leaf's, or perception's
    deep_plan = dataclasses.replace(plan, grasp_offset=(0.8, 0.2, 0.1))
    assert executor._close_offset(deep_plan, line) == (deep_plan.grasp_offset, (0.0, 0.0))  # deeper
    off = PrimitiveExecutor(PrimitiveConfig(close_slide_min_depth=-1.0))
    assert off._close_offset(plan, line) == same  # -1: the trial's own g
    assert PrimitiveConfig().close_slide_min_depth == 0.5  # the default, by its rule


@pytest.mark.parametrize("chord_rad", [0.0, 0.6], ids=["one-straight-line", "chords"])
def test_a_leaf_opened_past_1_3_rad_is_driven_back_round_its_hinge_without_a_trip(chord_rad: float) -> None:
    # gen:C:2021 (a 0.58 m leaf) opens 1.39 rad at seed 0; one straight line back strays 12 cm from the
    # handle's arc and trips joint 5, chords of 0.6 rad bring the leaf back with no trip (issue 21).
    config = load_config(ROOT / "harness/experiments/perception.toml")
    primitives = dataclasses.replace(config.primitives, close_leaf_chord_rad=chord_rad)
    trial = close_after_expert(
        "gen:C:2021", seed=0, config=dataclasses.replace(config, primitives=primitives)
    )
    assert trial.reward == 1, trial
    assert trial.opening > 1.3, trial
    assert trial.closed_after, trial  # by the script or, after it, the operator
    assert trial.close_trips == (0 if chord_rad else 2), trial
