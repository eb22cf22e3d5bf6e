"""Damaged run data through the CLI (issue 20): a corrupt trial record or image is found before the
robot moves, `owmm trials list` lists it as damaged beside the others, and a checkpoint whose bytes
changed is refused naming the file; each exits 2."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from agent.service.exits import EXIT_DONE, EXIT_PERMANENT
from agent.service.runlock import LOCK_NAME
from tests.policy.test_checkpoint_checksums import _flip_16_bytes_of_the_optimizer_state

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 300.0  # only so that a hung child fails the test; nothing is timed


def _owmm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agent", *args], cwd=REPO, capture_output=True, text=True, timeout=WAIT_S,
        stdin=subprocess.DEVNULL, check=False,
    )  # fmt: skip


def _adapt(tiny: tuple[Path, Path, Path], run_dir: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    config, demos, checkpoint = tiny
    return _owmm("--config", str(config), "adapt", "--object", "D1", "--iterations", "1", "--rollouts",
                 "3", "--reward", "sim", "--checkpoint", str(checkpoint), "--demos", str(demos),
                 "--run-dir", str(run_dir), *extra)  # fmt: skip


@pytest.fixture(scope="module")
def finished(tiny: tuple[Path, Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    done = _adapt(tiny, run_dir)
    assert done.returncode == EXIT_DONE, done.stderr
    return run_dir


@pytest.fixture
def run_dir(finished: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(finished, copy)
    return copy


def _flip(path: Path, at: int = 100, n: int = 16) -> None:
    data = bytearray(path.read_bytes())
    for i in range(at, at + n):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _contents(run_dir: Path) -> dict[str, bytes]:
    files = (p for p in sorted(run_dir.rglob("*")) if p.is_file() and p.name != LOCK_NAME)
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in files}


@pytest.mark.parametrize("name", ["I_s.png", "record.json"])
def test_trials_list_shows_a_damaged_trial_with_the_reason_and_every_other_trial(
    run_dir: Path, name: str
) -> None:
    _flip(run_dir / "trials" / "000001" / name, at=40)
    listed = _owmm("trials", "list", str(run_dir))
    assert listed.returncode == EXIT_PERMANENT, listed.stderr
    lines = listed.stdout.splitlines()
    assert [line.split()[0] for line in lines[2:5]] == ["0", "1", "2"]
    assert f"1 damaged: {run_dir}/trials/000001/{name}" in lines[3]
    assert "damaged" not in lines[2] + lines[4]
    assert "1 damaged trial(s) of 3" in listed.stderr
    assert "Traceback" not in listed.stderr


def test_a_resume_with_a_corrupt_trial_image_exits_2_before_the_robot_opens_and_changes_nothing(
    tiny: tuple[Path, Path, Path], run_dir: Path
) -> None:
    _flip(run_dir / "trials" / "000002" / "I_s.png", at=40)
    before = _contents(run_dir)
    resumed = _adapt(tiny, run_dir, "--resume")
    assert resumed.returncode == EXIT_PERMANENT, resumed.stderr
    assert "trial 2:" in resumed.stderr
    assert "trials/000002/I_s.png: checksum mismatch" in resumed.stderr
    assert "robot closed" not in resumed.stderr  # it never opened (the checkpoint test sees the line)
    assert "Traceback" not in resumed.stderr
    assert _contents(run_dir) == before


def test_a_resume_from_a_checkpoint_with_flipped_optimizer_state_exits_2_naming_the_file(
    tiny: tuple[Path, Path, Path], run_dir: Path
) -> None:
    checkpoint = run_dir / "checkpoints" / "policy-v00001.pt"
    _flip_16_bytes_of_the_optimizer_state(checkpoint)
    resumed = _adapt(tiny, run_dir, "--resume")
    assert resumed.returncode == EXIT_PERMANENT, resumed.stderr
    assert f"{checkpoint}: corrupt policy checkpoint: its sha256" in resumed.stderr
    assert "robot closed: base and arm commanded zero" in resumed.stderr  # opened, not moved, closed
    assert "Traceback" not in resumed.stderr
