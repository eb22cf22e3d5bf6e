"""Checkpoints round-trip exactly; a damaged or mismatched one is a DataError naming the file."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.errors import DataError
from agent.policy import PolicyTrainer, TrainerConfig, read_checkpoint
from tests.policy.bandit import noisy_demos, render, tiny_policy_config

pytestmark = pytest.mark.unit

FAST = TrainerConfig(bc_max_epochs=3, online_gradient_steps=2)


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("bc")
    PolicyTrainer(tiny_policy_config(), FAST, run_dir).train_bc(noisy_demos(np.random.default_rng(0), 3))
    return run_dir


def test_round_trip_restores_identical_weights_and_version(bc_run: Path) -> None:
    first = PolicyTrainer(tiny_policy_config(), FAST, bc_run)
    second = PolicyTrainer(tiny_policy_config(), FAST, bc_run)
    assert first.version == second.version == 0
    for (name, a), b in zip(
        first.policy.network.state_dict().items(), second.policy.network.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), name


def test_round_trip_gives_the_same_samples(bc_run: Path) -> None:
    image = render("lever", np.random.default_rng(3))
    a = PolicyTrainer(tiny_policy_config(), FAST, bc_run).policy.sample(image, seed=7)
    b = PolicyTrainer(tiny_policy_config(), FAST, bc_run).policy.sample(image, seed=7)
    assert a == b


def test_truncated_checkpoint_is_a_clear_error(bc_run: Path, tmp_path: Path) -> None:
    data = (bc_run / "checkpoints" / "policy-v00000.pt").read_bytes()
    broken = tmp_path / "checkpoints" / "policy-v00000.pt"
    broken.parent.mkdir()
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"policy-v00000\.pt: corrupt or truncated policy checkpoint"):
        PolicyTrainer(tiny_policy_config(), FAST, tmp_path)


def test_a_corrupt_latest_version_is_not_replaced_by_an_older_one(bc_run: Path, tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    (folder / "policy-v00000.pt").write_bytes((bc_run / "checkpoints" / "policy-v00000.pt").read_bytes())
    (folder / "policy-v00001.pt").write_bytes(b"garbage")
    with pytest.raises(DataError, match="policy-v00001"):
        PolicyTrainer(tiny_policy_config(), FAST, tmp_path)
    assert (folder / "policy-v00001.pt").read_bytes() == b"garbage"


def test_checkpoint_for_another_network_is_a_mismatch_error(bc_run: Path) -> None:
    other = dataclasses.replace(tiny_policy_config(), hidden_dim=16)
    with pytest.raises(
        DataError, match=r"different policy config \(hidden_dim: checkpoint 32 vs config 16\)"
    ):
        read_checkpoint(bc_run / "checkpoints" / "policy-v00000.pt", other)


def test_a_file_that_is_not_a_policy_checkpoint_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(DataError, match="not an owmm policy checkpoint"):
        read_checkpoint(path, tiny_policy_config())


def test_runtime_settings_do_not_make_a_mismatch(bc_run: Path) -> None:
    other = dataclasses.replace(tiny_policy_config(), num_threads=2)
    assert read_checkpoint(bc_run / "checkpoints" / "policy-v00000.pt", other)["version"] == 0


def test_bc_refuses_to_overwrite_an_existing_checkpoint(bc_run: Path) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), FAST, bc_run)
    with pytest.raises(DataError, match="already has checkpoints"):
        trainer.train_bc(noisy_demos(np.random.default_rng(0), 3))


def test_a_flipped_bit_in_the_weights_is_caught_by_the_checksum(bc_run: Path, tmp_path: Path) -> None:
    source = bc_run / "checkpoints" / "policy-v00000.pt"
    weights = PolicyTrainer(tiny_policy_config(), FAST, bc_run).policy.network.state_dict()
    data = bytearray(source.read_bytes())
    needle = weights["conditional.2.weight"].numpy().tobytes()
    at = bytes(data).find(needle)
    assert at >= 0
    data[at + len(needle) // 2] ^= 0x01
    damaged = tmp_path / "policy-v00000.pt"
    damaged.write_bytes(bytes(data))
    with pytest.raises(DataError, match="do not match their checksum"):
        read_checkpoint(damaged, tiny_policy_config())


def test_any_unpickling_failure_is_a_data_error_naming_the_file(
    bc_run: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Seen while flipping random bytes of a checkpoint: torch.load raised a bare KeyError.
    def damaged_load(*args: object, **kwargs: object) -> object:
        raise KeyError(202)

    monkeypatch.setattr(torch, "load", damaged_load)
    with pytest.raises(DataError, match=r"policy-v00000\.pt: corrupt or truncated"):
        read_checkpoint(bc_run / "checkpoints" / "policy-v00000.pt", tiny_policy_config())
