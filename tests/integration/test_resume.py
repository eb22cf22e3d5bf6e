"""Resume after `owmm adapt` is killed (SIGKILL) mid-run, on the real wiring: no trial lost or doubled."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import main
from agent.trials import TrialStore

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_a_killed_adapt_run_resumes_at_the_next_trial_and_completes(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    run_dir = tmp_path / "run"
    args = ["--config", str(config), "adapt", "--object", "C1", "--iterations", "1", "--rollouts", "3",
            "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos),
            "--run-dir", str(run_dir)]  # fmt: skip
    child = subprocess.Popen(
        [sys.executable, "-m", "agent", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert child.stdout is not None
    for line in child.stdout:  # the progress line comes after the trial and the state are committed
        if "trial 1 of 3" in line:  # pybullet writes to the same stdout without newlines
            child.send_signal(signal.SIGKILL)
            break
    child.wait(timeout=60)
    assert child.returncode == -signal.SIGKILL
    store = TrialStore.open_existing(run_dir)
    first = (run_dir / "trials" / "000000" / "record.json").read_bytes()
    done_at_kill = store.recover().state.trials_done
    assert 1 <= done_at_kill < 3

    assert main([*args, "--resume"]) == 0

    state = TrialStore.open_existing(run_dir).read_state()
    assert (state.trials_done, state.updates_done, state.policy_version) == (3, 1, 1)
    assert store.trial_indices() == [0, 1, 2]
    assert (run_dir / "trials" / "000000" / "record.json").read_bytes() == first  # not redone
    assert [store.load_trial(i).action.policy_version for i in range(3)] == [0, 0, 0]
