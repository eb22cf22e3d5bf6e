"""`owmm trials list|show`: a person can read what a run did."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import pytest

from agent.cli import trials_cmd
from agent.errors import DataError
from agent.safety import SafetyEvent
from agent.trials import TrialStore
from agent.trials.record import ClosePlan, CloseReport
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit


def _run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="owmm")
    trials_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["trials", *argv])
    status: int = args.func(args)
    return status


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    store = TrialStore.create(tmp_path / "run-test", MANIFEST)
    store.write_trial(make_record(0, reward=1))
    store.write_trial(make_record(1, tripped=True))
    return store.run_dir


def test_list_shows_each_trial_and_success_per_iteration(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run("list", str(run_dir)) == 0
    out = capsys.readouterr().out
    assert "safety" in out
    assert "iteration 1: 1/2 opened (50 %)" in out
    assert "opened per sampling policy version: v0 1/2" in out
    assert "hands on ([adapt] deploy): 'final' version 0, 'best_practised' version 0" in out


def test_show_prints_the_reward_source_and_the_reset_error(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run("show", str(run_dir), "1") == 0
    out = capsys.readouterr().out
    assert "reward          -1 from safety" in out
    assert "reset error     x +0.0020 m" in out


def test_show_of_a_missing_trial_is_a_data_error(run_dir: Path) -> None:
    with pytest.raises(DataError, match="no trial 7"):
        _run("show", str(run_dir), "7")


def test_list_of_a_folder_that_is_not_a_run_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not a run folder"):
        _run("list", str(tmp_path))


def test_show_says_how_the_object_was_closed_and_the_store_keeps_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = TrialStore.create(tmp_path / "run-test", MANIFEST)
    trip = SafetyEvent(20, "joint current over threshold", 1, 6.5, 5.0)
    close = CloseReport(
        method="operator",
        scripted_ok=False,
        detail="the routine ran to its end but the object reads open",
        duration_s=12.5,
        safety_events=(trip,),
        operator_requests=1,
    )
    plan = ClosePlan(
        hook_closed=(0.9, -0.1, 0.95),
        grasp_offset=(0.1, -0.2, 0.0),
        view_distance=0.95,
        handle_closed=(0.92, -0.1, 0.94),
        handle_normal=(-1.0, 0.0),
        hook_released=(0.5, 0.1, 0.95),
        hook_path=((0.9, -0.1, 0.95), (0.7, -0.05, 0.95), (0.5, 0.1, 0.95)),
    )
    store.write_trial(dataclasses.replace(make_record(0, reward=1), close=close, close_plan=plan))
    store.write_trial(make_record(1, reward=0))
    assert store.load_trial(0).close == close
    assert store.load_trial(0).close_plan == plan
    assert store.summary(0).close == "operator"
    assert (store.load_trial(1).close, store.summary(1).close) == (None, None)
    assert _run("show", str(store.run_dir), "0") == 0
    out = capsys.readouterr().out
    assert "closed          by the operator in 12.5 s, the operator asked 1 time(s): the routine ran" in out
    assert "  - close trip: joint current over threshold" in out
    assert _run("show", str(store.run_dir), "1") == 0
    assert "closed          not needed" in capsys.readouterr().out


def test_show_lists_a_reward_correction_under_the_reward(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = TrialStore.create(tmp_path / "run-test", MANIFEST)
    store.write_trial(make_record(0, reward=1))
    store.correct_reward(0, 0, wall_time_ns=1_700_000_000_000_000_000, source="console")
    assert _run("show", str(store.run_dir), "0") == 0
    out = capsys.readouterr().out
    assert "reward          0 from sim" in out
    assert "  corrected     +1 -> 0 from the console at 20" in out
