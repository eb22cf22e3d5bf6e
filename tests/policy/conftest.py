"""Fixtures shared by the policy tests: a few bandit demos and a BC checkpoint trained on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.episodes import Episode
from agent.policy import PolicyTrainer, TrainerConfig
from tests.policy.bandit import noisy_demos, tiny_policy_config


@pytest.fixture(scope="module")
def demos() -> list[Episode]:
    return noisy_demos(np.random.default_rng(0), 3)


@pytest.fixture(scope="module")
def bc_checkpoint(tmp_path_factory: pytest.TempPathFactory, demos: list[Episode]) -> Path:
    """Three BC epochs (only the bc_* settings shape it), written as version 0."""
    config = TrainerConfig(bc_max_epochs=3)
    return (
        PolicyTrainer(tiny_policy_config(), config, tmp_path_factory.mktemp("bc")).train_bc(demos).checkpoint
    )
