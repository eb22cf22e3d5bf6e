"""Helpers of the integration tests: a tiny policy config file and a tiny BC checkpoint made here."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from agent.config import AgentConfig, load_config
from agent.episodes import Episode, save_episode
from agent.policy.trainer import PolicyTrainer
from agent.types import PrimitiveType

# A policy small enough to train in a second on CPU; the rest is the embedded default (the sim).
TINY_CONFIG = """
[policy]
image_size_px = 32
encoder_channels = [8, 16]
encoder_pool_cells = 2
feature_dim = 16
hidden_dim = 16

[trainer]
bc_max_epochs = 3
bc_patience_epochs = 2
online_gradient_steps = 2
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(config file, demos folder, BC checkpoint): synthetic demos (the expert's actions for a drawer
    pull on noise images); the tests check wiring, not what BC learns."""
    root = tmp_path_factory.mktemp("tiny")
    config_path = root / "tiny.toml"
    config_path.write_text(TINY_CONFIG)
    config: AgentConfig = load_config(config_path)
    demos = root / "demos"
    rng = np.random.default_rng(0)
    for k in range(6):
        episode = Episode(
            image_rgb=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
            image_depth_m=rng.uniform(0.5, 2.0, (32, 32)).astype(np.float32),
            grasp_offset=(0.0, 0.0, 0.0),
            types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
            params=(-0.6, -0.6),
            object_id="synthetic",
            source="test",
            stamp_ns=time.time_ns(),
            success=True,
        )
        save_episode(demos / f"demo-{k}", episode)
    from agent.episodes import load_episodes

    trainer = PolicyTrainer(config.policy, config.trainer, root / "bc")
    checkpoint = trainer.train_bc(load_episodes(demos)).checkpoint
    return config_path, demos, checkpoint
