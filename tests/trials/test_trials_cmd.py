"""`owmm trials list|show`: a person can read what a run did."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from agent.cli import trials_cmd
from agent.errors import DataError
from agent.trials import TrialStore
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
