"""`owmm adapt` end to end on one simulated object: the real executor, resets, sim reward and trainer."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.cli import EXIT_BAD_INPUT, main
from agent.trials import TrialStore
from tests.service_unit import exec_start_argv
from tests.sim.partnet_fixture import write_object

REPO = Path(__file__).resolve().parents[2]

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


def test_the_service_command_line_starts_the_run_once_and_resumes_it_after(
    tiny: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # systemd/owmm-agent.service's ExecStart, with the simulator's tiny config in place of
    # /etc/owmm/agent.toml and the run folder under tmp_path: every start runs the same command.
    config, demos, checkpoint = tiny
    env = {"OWMM_OBJECT": "D1", "OWMM_CHECKPOINT": str(checkpoint), "OWMM_DEMOS": str(demos)}
    # The hardware file is the unit's template: checked before the run (it loads), not read by the sim.
    hardware = REPO / "systemd" / "etc" / "owmm" / "hardware.toml"
    argv = [
        word.replace("/etc/owmm/agent.toml", str(config))
        .replace("/etc/owmm/hardware.toml", str(hardware))
        .replace("/var/lib/owmm", str(tmp_path))
        for word in exec_start_argv(env)[1:]
    ]
    budget = ["--iterations", "1", "--rollouts", "1"]
    assert main([*argv, *budget]) == 0  # the first start: no run yet, begun from the checkpoint
    run_dir = tmp_path / "runs" / "D1"
    assert TrialStore.open_existing(run_dir).read_state().trials_done == 1
    assert main([*argv, *budget]) == 0  # a restart: the finished run is read back, nothing added
    assert TrialStore.open_existing(run_dir).trial_indices() == [0]
    assert "run D1 (resumed): 1 trials" in capsys.readouterr().out


def test_resume_without_a_run_or_a_checkpoint_is_a_data_error(tmp_path: Path) -> None:
    args = ["adapt", "--object", "D1", "--run-dir", str(tmp_path / "none"), "--resume"]
    assert main(args) == EXIT_BAD_INPUT


def test_adapt_on_a_partnet_object_writes_one_run_folder_by_default(
    tiny: tuple[Path, Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config, demos, checkpoint = tiny
    folder = write_object(tmp_path / "objects" / "StorageFurniture" / "0001")
    monkeypatch.chdir(tmp_path)
    status = main(
        ["--config", str(config), "adapt", "--object", f"partnet:{folder}:link_1", "--iterations", "1",
         "--rollouts", "1", "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos)]
    )  # fmt: skip
    assert status == 0
    (run_dir,) = (tmp_path / "runs").iterdir()  # not a tree named after the object's path
    assert run_dir.name.startswith("adapt-partnet_")
    assert TrialStore.open_existing(run_dir).read_state().trials_done == 1
