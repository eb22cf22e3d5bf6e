"""Policy settings load strictly from TOML tables; pretrained encoder weights come only from a local file."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from agent.config import from_mapping
from agent.errors import ConfigError, DataError, DeviceError
from agent.policy import Policy, PolicyConfig, TrainerConfig
from agent.policy.networks import ImageEncoder
from tests.policy.bandit import tiny_policy_config

pytestmark = pytest.mark.unit


def test_policy_config_loads_from_a_table() -> None:
    config = from_mapping(
        PolicyConfig, {"image_size_px": 64, "encoder_channels": [8, 8], "pretrained_encoder_path": "/w.pt"}
    )
    assert config.encoder_channels == (8, 8)
    assert config.pretrained_encoder_path == Path("/w.pt")


def test_log_std_init_outside_its_bounds_names_the_key() -> None:
    with pytest.raises(ConfigError, match="param_log_std_init"):
        from_mapping(PolicyConfig, {"param_log_std_init": -3.0})


def test_reward_baseline_must_be_a_known_mode() -> None:
    with pytest.raises(ConfigError, match="reward_baseline"):
        from_mapping(TrainerConfig, {"reward_baseline": "ema"})


def test_pretrained_encoder_weights_load_from_a_local_file(tmp_path: Path) -> None:
    config = tiny_policy_config()
    source = ImageEncoder(config)
    path = tmp_path / "encoder.pt"
    torch.save({"encoder": source.state_dict()}, path)
    policy = Policy(dataclasses.replace(config, pretrained_encoder_path=path))
    for name, value in source.state_dict().items():
        assert torch.equal(policy.network.encoder.state_dict()[name], value), name


def test_pretrained_weights_for_another_encoder_are_a_data_error(tmp_path: Path) -> None:
    path = tmp_path / "encoder.pt"
    torch.save(ImageEncoder(dataclasses.replace(tiny_policy_config(), feature_dim=8)).state_dict(), path)
    with pytest.raises(DataError, match="do not fit this encoder"):
        Policy(dataclasses.replace(tiny_policy_config(), pretrained_encoder_path=path))


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without CUDA")
def test_cuda_without_a_cuda_device_is_a_device_error() -> None:
    with pytest.raises(DeviceError, match="no CUDA device"):
        Policy(dataclasses.replace(tiny_policy_config(), device="cuda"))


@pytest.mark.parametrize(
    "changes",
    [
        {"online_optimizer": "SGD"},
        {"reward_baseline": "mean"},
        {"online_learning_rate": float("nan")},
        {"alpha": float("nan")},
        {"grad_clip_norm": 0.0},
        {"grad_clip_norm": float("inf")},
    ],
)
def test_trainer_config_refuses_a_misspelt_mode_or_nan(changes: dict[str, object]) -> None:
    # Without the check a misspelt optimiser ran Adam and an unknown baseline normalised rewards.
    with pytest.raises(ValueError, match=next(iter(changes))):
        TrainerConfig(**changes)  # type: ignore[arg-type]


def test_policy_config_refuses_an_unknown_device_when_built_directly() -> None:
    with pytest.raises(ValueError, match="device"):
        PolicyConfig(device="tpu")  # type: ignore[arg-type]
