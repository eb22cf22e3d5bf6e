"""LoopPolicy meets the adaptation loop's Policy protocol: sample, update, save, load."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agent.episodes import Episode
from agent.errors import DataError
from agent.policy import PolicyTrainer, TrainerConfig
from agent.policy.loop_adapter import LoopPolicy
from agent.trials import TrialRecord
from tests.policy.bandit import render, tiny_policy_config
from tests.trials.factory import make_record

pytestmark = pytest.mark.unit

FAST = TrainerConfig(bc_max_epochs=3, online_gradient_steps=2)


def _policy(tmp_path: Path, bc: Path, demos: list[Episode]) -> LoopPolicy:
    return LoopPolicy(PolicyTrainer(tiny_policy_config(), FAST, tmp_path, init_checkpoint=bc), demos)


def _records(policy: LoopPolicy) -> list[TrialRecord]:
    records = []
    for i in range(4):
        image = render("knob", np.random.default_rng(i))
        action = policy.sample(image, None, np.random.default_rng([7, i]))
        records.append(
            dataclasses.replace(
                make_record(i, reward=i % 2), start_rgb=image, start_depth_m=None, action=action
            )
        )
    return records


def test_sampling_with_the_same_generator_state_gives_the_same_action(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    policy = _policy(tmp_path, bc_checkpoint, demos)
    image = render("lever", np.random.default_rng(0))
    a = policy.sample(image, None, np.random.default_rng(5))
    b = policy.sample(image, None, np.random.default_rng(5))
    assert a == b
    assert a.policy_version == 0


def test_update_then_save_then_load_restores_that_version(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    policy = _policy(tmp_path / "run", bc_checkpoint, demos)
    folder = tmp_path / "loop-checkpoints"
    policy.save(folder)
    assert policy.update(_records(policy)) == 1
    policy.save(folder)
    image = render("drawer", np.random.default_rng(1))
    expected = policy.sample(image, None, np.random.default_rng(2))
    fresh = _policy(tmp_path / "other", bc_checkpoint, demos)
    fresh.load(folder, 1)
    assert fresh.version == 1
    assert fresh.sample(image, None, np.random.default_rng(2)) == expected


def test_a_redone_update_may_replace_the_checkpoint_of_its_version(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    policy = _policy(tmp_path / "run", bc_checkpoint, demos)
    folder = tmp_path / "loop-checkpoints"
    policy.save(folder)
    records = _records(policy)
    policy.update(records)
    policy.save(folder)
    image = render("drawer", np.random.default_rng(1))
    first = policy.sample(image, None, np.random.default_rng(2))
    policy.load(folder, 0)  # the loop resumes at the version its state file recorded, and redoes
    policy.update(records)
    policy.save(folder)
    assert sorted(p.name for p in folder.glob("*.pt")) == ["policy-v00000.pt", "policy-v00001.pt"]
    policy.load(folder, 1)
    assert policy.sample(image, None, np.random.default_rng(2)) == first


def test_loading_a_missing_version_is_a_data_error(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    with pytest.raises(DataError, match="policy-v00003"):
        _policy(tmp_path, bc_checkpoint, demos).load(tmp_path, 3)
