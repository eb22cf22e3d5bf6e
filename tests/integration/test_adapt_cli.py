"""`owmm adapt` end to end on one simulated object: the real executor, resets, sim reward and trainer."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.cli import main
from agent.trials import TrialStore

pytestmark = pytest.mark.sim


def test_adapt_runs_one_iteration_on_a_simulated_drawer_and_records_every_trial(
    tiny: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config, demos, checkpoint = tiny
    run_dir = tmp_path / "run"
    status = main(
        ["--config", str(config), "adapt", "--object", "D1", "--iterations", "1", "--rollouts", "2",
         "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos),
         "--run-dir", str(run_dir)]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert status == 0
    assert "trial 2 of 2 (iteration 1, rollout 2)" in out
    handed_on = run_dir / "checkpoints" / "policy-v00001.pt"  # the default rule: the final version
    assert f"handed on ([adapt] deploy = 'final'): version 1, {handed_on}" in out
    store = TrialStore.open_existing(run_dir)
    state = store.read_state()
    assert (state.trials_done, state.updates_done, state.policy_version) == (2, 1, 1)
    trials = [store.load_trial(i) for i in store.trial_indices()]
    assert all(t.reward in (-1, 0, 1) for t in trials)
    assert all(t.reward_source in ("sim", "safety") for t in trials)
    assert all(t.grasp_target.source == "privileged" for t in trials)
    assert all(t.reset is not None for t in trials)
    assert (run_dir / "checkpoints" / "policy-v00001.pt").exists()


def test_adapt_refuses_to_overwrite_a_run_without_resume(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    run_dir = tmp_path / "run"
    args = ["--config", str(config), "adapt", "--object", "D1", "--iterations", "1", "--rollouts", "1",
            "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos),
            "--run-dir", str(run_dir)]  # fmt: skip
    assert main(args) == 0
    assert main(args) == 2  # DataError: pass --resume
    assert main([*args, "--resume"]) == 0  # the finished run is read back, nothing is added
    assert TrialStore.open_existing(run_dir).read_state().trials_done == 1


def test_eval_runs_a_fixed_policy_and_writes_every_trial(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, _, checkpoint = tiny
    out = tmp_path / "eval.json"
    status = main(
        ["--config", str(config), "eval", "--object", "D1", "--checkpoint", str(checkpoint), "--trials", "2",
         "--greedy", "--reward", "sim", "--out", str(out)]
    )  # fmt: skip
    assert status == 0
    body = json.loads(out.read_text())
    assert [t["index"] for t in body["trials"]] == [0, 1]
    assert all(t["policy_version"] == 0 and t["reward"] in (-1, 0, 1) for t in body["trials"])
