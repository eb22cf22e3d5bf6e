"""A failed trial (the loop could not run it) as a durable record, beside the records from before."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from agent.cli import trials_cmd
from agent.errors import DataError
from agent.trials import FAILED_REWARD_SOURCE, TrialFailure, TrialRecord, TrialStore
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit


@pytest.fixture
def store(tmp_path: Path) -> TrialStore:
    return TrialStore.create(tmp_path / "run-test", MANIFEST)


def _failed(index: int) -> TrialRecord:
    return dataclasses.replace(
        make_record(index),
        action=None,
        grasp_target=None,
        final_rgb=None,
        reward=0,
        reward_source=FAILED_REWARD_SOURCE,
        reward_reason="trial failed (no_grasp_target): no handle",
        safety_events=(),
        failure=TrialFailure(kind="no_grasp_target", reason="no handle", policy_version=4),
    )


def test_a_failed_trial_reads_back_exactly_as_written(store: TrialStore) -> None:
    store.write_trial(_failed(0))
    loaded = store.load_trial(0)
    assert (loaded.failure, loaded.action, loaded.grasp_target, loaded.final_rgb) == (
        TrialFailure(kind="no_grasp_target", reason="no handle", policy_version=4),
        None,
        None,
        None,
    )
    assert (loaded.reward, loaded.policy_version, loaded.failed) == (0, 4, True)
    assert np.array_equal(loaded.start_rgb, _failed(0).start_rgb)


def test_a_failed_trial_lists_with_its_kind_and_version_and_no_types(store: TrialStore) -> None:
    store.write_trial(_failed(0))
    summary = store.summary(0)
    assert (summary.failure, summary.types, summary.policy_version, summary.reward) == (
        "no_grasp_target",
        (),
        4,
        0,
    )


def test_a_trial_that_ran_is_written_without_a_failure_key_as_before_and_reads_as_not_failed(
    store: TrialStore,
) -> None:
    store.write_trial(make_record(0))
    body = json.loads((store.trial_dir(0) / "record.json").read_text())["body"]
    assert "failure" not in body  # the record of a trial that ran keeps the format of before
    assert (store.load_trial(0).failure, store.summary(0).failure) == (None, None)


@pytest.mark.parametrize(
    "change",
    [
        {"reward": -1},  # a failed trial earns the loop's 0, never a trip's -1
        {"action": make_record(0).action},  # a failed trial sampled nothing
    ],
)
def test_a_failed_trial_that_claims_more_than_it_did_is_refused(change: dict[str, object]) -> None:
    with pytest.raises(DataError):
        dataclasses.replace(_failed(0), **change)  # type: ignore[arg-type]


def test_a_trial_without_an_action_must_say_why_it_failed() -> None:
    with pytest.raises(DataError, match="exactly a failed trial has no action"):
        dataclasses.replace(make_record(0), action=None)


def test_a_failure_of_an_unknown_kind_is_refused() -> None:
    with pytest.raises(DataError, match="kind 'flat tyre'"):
        TrialFailure(kind="flat tyre", reason="x", policy_version=0)  # type: ignore[arg-type]


def test_trials_list_and_show_say_a_trial_failed_and_why(
    store: TrialStore, capsys: pytest.CaptureFixture[str]
) -> None:
    store.write_trial(_failed(0))
    parser = argparse.ArgumentParser(prog="owmm")
    trials_cmd.register(parser.add_subparsers(dest="command", required=True))
    for argv in (["trials", "list", str(store.run_dir)], ["trials", "show", str(store.run_dir), "0"]):
        args = parser.parse_args(argv)
        assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "(failed: no_grasp_target)" in out
    assert "failed          no_grasp_target: no handle" in out
    assert "grasp target    none" in out
