"""`kill -9` in the middle of a trial or an update: the resumed run loses at most the trial in flight,
counts nothing twice, and ends exactly where an uninterrupted run ends."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agent.trials import TrialStore
from tests.loop import crash_runner

pytestmark = [pytest.mark.unit, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
TOTAL = crash_runner.ITERATIONS * crash_runner.ROLLOUTS
BLOCK_TIMEOUT_S = 120.0


def _run(run_dir: Path, *flags: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.loop.crash_runner", str(run_dir), *flags],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONHASHSEED": "0"},
    )


def _kill_when_blocked(run_dir: Path, *flags: str) -> str:
    proc = _run(run_dir, *flags)
    assert proc.stdout is not None
    # Wait for the child to reach the chosen point; a generous bound only so that a child that hangs
    # elsewhere fails the test instead of hanging the suite.
    ready, _, _ = select.select([proc.stdout], [], [], BLOCK_TIMEOUT_S)
    line = proc.stdout.readline() if ready else f"no BLOCKED line within {BLOCK_TIMEOUT_S} s"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert line.startswith("BLOCKED"), line
    return line.strip()


def _finish(run_dir: Path, *flags: str) -> dict[str, int]:
    proc = _run(run_dir, *flags)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    result: dict[str, int] = json.loads(out.strip().splitlines()[-1].removeprefix("DONE "))
    return result


def _outcome(run_dir: Path) -> tuple[object, ...]:
    """Everything that must match an uninterrupted run: trials, updates, the final policy."""
    store = TrialStore.open_existing(run_dir)
    trials = [
        (r.trial_index, r.iteration, r.rollout, r.action.params, r.reward, r.reward_source, r.policy_version)
        for r in store.load_trials(store.trial_indices())
    ]
    updates = [(u.iteration, u.from_version, u.to_version, u.trial_indices) for u in store.updates()]
    state = store.read_state()
    checkpoint = json.loads((store.checkpoint_dir / f"policy-{state.policy_version:04d}.json").read_text())
    return (trials, updates, state.trials_done, state.updates_done, state.policy_version, checkpoint)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, ...]:
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    assert _finish(run_dir) == {"trials": TOTAL, "version": crash_runner.ITERATIONS}
    return _outcome(run_dir)


def test_kill_in_the_middle_of_a_trial_loses_only_that_trial(
    tmp_path: Path, reference: tuple[object, ...]
) -> None:
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, "--block-execute", "4") == "BLOCKED execute 4"
    store = TrialStore.open_existing(run_dir)
    assert (store.trial_indices(), store.read_state().in_flight_trial) == ([0, 1, 2, 3], 4)
    _finish(run_dir)
    assert _outcome(run_dir) == reference


def test_kill_in_the_middle_of_an_update_redoes_it_once(
    tmp_path: Path, reference: tuple[object, ...]
) -> None:
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, "--block-update", "1") == "BLOCKED update 1"
    store = TrialStore.open_existing(run_dir)
    assert (len(store.trial_indices()), len(store.updates()), store.read_state().policy_version) == (6, 1, 1)
    _finish(run_dir)
    assert _outcome(run_dir) == reference


def test_kill_in_an_update_on_the_whole_run_redoes_it_on_the_same_trials(tmp_path: Path) -> None:
    reference_dir = tmp_path / "reference"
    _finish(reference_dir, "--update-batch", "run")
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, "--update-batch", "run", "--block-update", "2") == "BLOCKED update 2"
    _finish(run_dir, "--update-batch", "run")
    outcome = _outcome(run_dir)
    assert outcome == _outcome(reference_dir)
    assert outcome[1][2] == (2, 2, 3, tuple(range(TOTAL)))  # the last update learnt from every trial


def test_kill_in_an_update_on_the_earlier_successes_redoes_it_on_the_same_trials(tmp_path: Path) -> None:
    flags = ("--update-batch", "successes")
    reference_dir = tmp_path / "reference"
    _finish(reference_dir, *flags)
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, *flags, "--block-update", "2") == "BLOCKED update 2"
    _finish(run_dir, *flags)
    outcome = _outcome(run_dir)
    assert outcome == _outcome(reference_dir)
    trials = outcome[0]
    assert isinstance(trials, list)
    last = 2 * crash_runner.ROLLOUTS  # the first trial of the last iteration
    earlier_successes = tuple(t[0] for t in trials[:last] if t[4] == 1)
    assert earlier_successes  # the fake door opens early, so the batch really carries old trials
    assert outcome[1][2] == (2, 2, 3, earlier_successes + tuple(range(last, TOTAL)))


def test_kill_after_the_checkpoint_but_before_the_update_record(
    tmp_path: Path, reference: tuple[object, ...]
) -> None:
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, "--block-after-save", "1") == "BLOCKED after save 1"
    store = TrialStore.open_existing(run_dir)
    assert (len(store.updates()), store.read_state().policy_version) == (0, 0)
    _finish(run_dir)
    assert _outcome(run_dir) == reference


def test_kill_in_the_close_routine_closes_the_door_again_on_resume(
    tmp_path: Path, reference: tuple[object, ...]
) -> None:
    run_dir = tmp_path / "run"
    assert _kill_when_blocked(run_dir, "--block-close", "0") == "BLOCKED close 0"
    door = json.loads((tmp_path / "run.door.json").read_text())
    assert door is True  # the success left it open and the close routine never ran
    _finish(run_dir)
    assert _outcome(run_dir) == reference  # a door left open would have rewarded the next trial


def test_kill_twice_in_one_run_still_completes_it(tmp_path: Path, reference: tuple[object, ...]) -> None:
    run_dir = tmp_path / "run"
    _kill_when_blocked(run_dir, "--block-execute", "1")
    _kill_when_blocked(run_dir, "--block-update", "2")
    assert _finish(run_dir) == {"trials": TOTAL, "version": crash_runner.ITERATIONS}
    assert _outcome(run_dir) == reference
