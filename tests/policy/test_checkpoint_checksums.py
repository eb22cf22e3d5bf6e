"""Every checkpoint file has a SHA-256 beside it, checked before loading; old files without one load."""

from __future__ import annotations

import hashlib
import io
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.episodes import Episode
from agent.errors import DataError
from agent.policy import OnlineTrial, PolicyTrainer, TrainerConfig
from agent.policy.checkpoints import (
    checkpoint_bytes,
    checksum_path,
    read_checkpoint,
    write_checkpoint,
)
from agent.service.exits import EXIT_PERMANENT, exit_status
from tests.policy.bandit import noisy_demos, render, tiny_policy_config

pytestmark = pytest.mark.unit

CONFIG = TrainerConfig(bc_max_epochs=3, online_gradient_steps=2)


@pytest.fixture(scope="module")
def updated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder whose version 1 holds an online optimiser's state (Adam's moments)."""
    demos: list[Episode] = noisy_demos(np.random.default_rng(0), 4)
    run_dir = tmp_path_factory.mktemp("run")
    trainer = PolicyTrainer(tiny_policy_config(), CONFIG, run_dir)
    trainer.train_bc(demos)
    rng = np.random.default_rng(0)
    trials = []
    for i in range(4):
        image = render("knob", rng)
        s = trainer.policy.sample(image)
        trials.append(
            OnlineTrial(image_rgb=image, image_depth_m=None, types=s.types, grasp_offset=s.grasp_offset,
                        params=s.params, reward=float(i % 2))
        )  # fmt: skip
    trainer.online_update(trials, demos)
    return run_dir / "checkpoints"


def _copy(folder: Path, tmp_path: Path, *, with_checksum: bool = True) -> Path:
    path = tmp_path / "policy-v00001.pt"
    path.write_bytes((folder / path.name).read_bytes())
    if with_checksum:
        checksum_path(path).write_bytes(checksum_path(folder / path.name).read_bytes())
    return path


def _flip_16_bytes_of_the_optimizer_state(path: Path) -> None:
    data = bytearray(path.read_bytes())
    payload = torch.load(io.BytesIO(bytes(data)), weights_only=True)
    moments = [v for s in payload["online_optimizer"]["state"].values() for v in s.values()
               if isinstance(v, torch.Tensor) and v.numel() >= 16]  # fmt: skip
    raw = max(moments, key=lambda t: t.numel()).contiguous().view(torch.uint8).numpy().tobytes()
    at = data.find(raw)
    assert at >= 0
    assert data.find(raw, at + 1) < 0
    for i in range(at, at + 16):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def test_every_checkpoint_file_has_a_sha256sum_line_beside_it(updated: Path) -> None:
    for version in (0, 1):
        path = updated / f"policy-v{version:05d}.pt"
        line = checksum_path(path).read_text()
        assert line == f"{hashlib.sha256(path.read_bytes()).hexdigest()}  {path.name}\n"


def test_16_flipped_bytes_in_the_optimizer_state_are_refused_naming_the_file(
    updated: Path, tmp_path: Path
) -> None:
    path = _copy(updated, tmp_path)
    _flip_16_bytes_of_the_optimizer_state(path)
    with pytest.raises(
        DataError, match=r"policy-v00001\.pt: corrupt policy checkpoint: its sha256"
    ) as caught:
        read_checkpoint(path, tiny_policy_config())
    assert exit_status(caught.value) == EXIT_PERMANENT


def test_flipped_optimizer_state_is_refused_even_without_the_checksum_file(
    updated: Path, tmp_path: Path
) -> None:
    path = _copy(updated, tmp_path, with_checksum=False)
    _flip_16_bytes_of_the_optimizer_state(path)
    with pytest.raises(DataError, match="optimiser state does not match its checksum"):
        read_checkpoint(path, tiny_policy_config())


def test_a_trainer_refuses_to_resume_from_a_corrupt_latest_checkpoint(updated: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    for name in ("policy-v00000.pt", "policy-v00001.pt"):
        for p in (updated / name, checksum_path(updated / name)):
            (run_dir / "checkpoints" / p.name).write_bytes(p.read_bytes())
    _flip_16_bytes_of_the_optimizer_state(run_dir / "checkpoints" / "policy-v00001.pt")
    with pytest.raises(DataError, match=r"policy-v00001\.pt: corrupt"):
        PolicyTrainer(tiny_policy_config(), CONFIG, run_dir)


def test_a_format_1_checkpoint_without_a_checksum_loads_with_a_warning(
    updated: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    payload = read_checkpoint(updated / "policy-v00001.pt", tiny_policy_config())
    old = {k: v for k, v in payload.items() if k != "optimizer_sha256"}
    old["format_version"] = 1
    path = tmp_path / "policy-v00001.pt"
    buffer = io.BytesIO()
    torch.save(old, buffer)
    path.write_bytes(buffer.getvalue())

    with caplog.at_level(logging.WARNING, logger="agent.policy.checkpoints"):
        loaded = read_checkpoint(path, tiny_policy_config())
    assert loaded["version"] == 1
    assert "written before checksums" in caplog.text


def test_a_checkpoint_with_nan_weights_is_never_written_and_an_old_one_is_refused(
    updated: Path, tmp_path: Path
) -> None:
    payload = read_checkpoint(updated / "policy-v00001.pt", tiny_policy_config())
    name = next(iter(payload["model"]))
    payload["model"][name] = torch.full_like(payload["model"][name], float("nan"))
    with pytest.raises(DataError, match="not written: NaN or inf in model"):
        write_checkpoint(tmp_path / "new.pt", payload)
    assert not (tmp_path / "new.pt").exists()

    old = tmp_path / "old.pt"  # what a run before the finite checks committed (its digests match)
    old.write_bytes(checkpoint_bytes(payload))
    with pytest.raises(DataError, match="holds NaN or inf in model"):
        read_checkpoint(old, tiny_policy_config())
