"""`owmm adapt` with a step size of 1e30 and no gradient clip (issue 20): no NaN or inf tensor is ever
committed, and the run goes on (`skip`) or stops with exit 2 (`stop`); a resume works."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agent.service.exits import EXIT_DONE, EXIT_PERMANENT
from agent.trials import TrialStore
from tests.integration.conftest import TINY_CONFIG

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 300.0  # only so that a hung child fails the test; nothing is timed


def _config(tmp_path: Path, on_non_finite: str) -> Path:
    path = tmp_path / "diverging.toml"
    text = TINY_CONFIG.replace(
        "[trainer]\n", '[trainer]\nonline_learning_rate = 1e30\ngrad_clip_norm = "unset"\n'
    )
    path.write_text(f'{text}\n[adapt]\non_non_finite_update = "{on_non_finite}"\n')
    return path


def _adapt(
    tiny: tuple[Path, Path, Path], config: Path, run_dir: Path, *extra: str
) -> subprocess.CompletedProcess[str]:
    _, demos, checkpoint = tiny
    args = ["--config", str(config), "adapt", "--object", "D1", "--iterations", "2", "--rollouts", "2",
            "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos),
            "--run-dir", str(run_dir), *extra]  # fmt: skip
    return subprocess.run(
        [sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True, timeout=WAIT_S,
        stdin=subprocess.DEVNULL, check=False,
    )  # fmt: skip


def _non_finite_tensors(path: Path) -> list[str]:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    found: list[str] = []

    def walk(value: object, where: str) -> None:
        if isinstance(value, torch.Tensor):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                found.append(where)
        elif isinstance(value, dict):
            for k, v in value.items():
                walk(v, f"{where}.{k}")
        elif isinstance(value, list | tuple):
            for i, v in enumerate(value):
                walk(v, f"{where}[{i}]")

    walk(payload, path.name)
    return found


def test_skip_refuses_every_diverging_update_commits_nothing_non_finite_and_resumes(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, run_dir = _config(tmp_path, "skip"), tmp_path / "run"
    done = _adapt(tiny, config, run_dir)
    assert done.returncode == EXIT_DONE, done.stderr
    store = TrialStore.open_existing(run_dir)
    updates = store.updates()
    assert [(u.from_version, u.to_version) for u in updates] == [(0, 0), (0, 0)]
    assert all(u.refused is not None and "refused" in u.refused for u in updates)
    checkpoints = sorted(store.checkpoint_dir.glob("policy-v*.pt"))
    assert [p.name for p in checkpoints] == ["policy-v00000.pt"]
    assert [t for p in checkpoints for t in _non_finite_tensors(p)] == []
    assert any("was refused (non-finite)" in n for n in store.load_trial(2).notes)

    resumed = _adapt(tiny, config, run_dir, "--resume")
    assert resumed.returncode == EXIT_DONE, resumed.stderr
    assert "policy version 0" in resumed.stdout
    assert "Traceback" not in resumed.stderr


def test_stop_exits_2_with_nothing_written_and_a_resume_stops_again_before_a_trial(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, run_dir = _config(tmp_path, "stop"), tmp_path / "run"
    stopped = _adapt(tiny, config, run_dir)
    assert stopped.returncode == EXIT_PERMANENT, stopped.stderr
    assert "non-finite update" in stopped.stderr
    assert "Traceback" not in stopped.stderr
    store = TrialStore.open_existing(run_dir)
    assert (store.trial_indices(), store.updates()) == ([0, 1], [])
    assert [p.name for p in store.checkpoint_dir.glob("policy-v*.pt")] == ["policy-v00000.pt"]

    again = _adapt(tiny, config, run_dir, "--resume")
    assert again.returncode == EXIT_PERMANENT, again.stderr
    assert store.trial_indices() == [0, 1]
