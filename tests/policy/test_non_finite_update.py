"""A policy update that goes NaN or inf is refused: version k stays, nothing non-finite is written."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.episodes import Episode
from agent.errors import NonFiniteUpdateError
from agent.policy import OnlineTrial, PolicyTrainer, TrainerConfig
from agent.policy.checkpoints import CheckpointStore
from tests.policy.bandit import noisy_demos, render, tiny_policy_config

pytestmark = pytest.mark.unit


def _past_its_range(config: TrainerConfig, **values: object) -> TrainerConfig:
    """`config` with `values` set past their physical ranges, which construction refuses (and so does
    every config file: tests/unit/test_config_bounds.py). The trainer's own guard must hold even so:
    an in-range step can diverge too, on data no range foresaw."""
    unchecked = dataclasses.replace(config)
    for name, value in values.items():
        object.__setattr__(unchecked, name, value)
    return unchecked


# The scenario: a step size of 1e30 and no gradient clip.
DIVERGING = _past_its_range(
    TrainerConfig(bc_max_epochs=3, online_gradient_steps=3, grad_clip_norm=None), online_learning_rate=1e30
)


@pytest.fixture(scope="module")
def demos() -> list[Episode]:
    return noisy_demos(np.random.default_rng(0), 4)


@pytest.fixture(scope="module")
def bc_checkpoint(tmp_path_factory: pytest.TempPathFactory, demos: list[Episode]) -> Path:
    return (
        PolicyTrainer(tiny_policy_config(), DIVERGING, tmp_path_factory.mktemp("bc"))
        .train_bc(demos)
        .checkpoint
    )


def _trials(trainer: PolicyTrainer, n: int) -> list[OnlineTrial]:
    rng = np.random.default_rng(0)
    trials = []
    for i in range(n):
        image = render("knob", rng)
        s = trainer.policy.sample(image)
        trials.append(
            OnlineTrial(image_rgb=image, image_depth_m=None, types=s.types, grasp_offset=s.grasp_offset,
                        params=s.params, reward=float(i % 2))
        )  # fmt: skip
    return trials


def _state(trainer: PolicyTrainer) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in trainer.policy.network.state_dict().items()}


def test_a_diverging_update_is_refused_and_leaves_the_policy_and_the_checkpoints_as_they_were(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), DIVERGING, tmp_path, init_checkpoint=bc_checkpoint)
    trials = _trials(trainer, 4)
    before = _state(trainer)

    with pytest.raises(NonFiniteUpdateError, match=r"refused .* version 0 stays current"):
        trainer.online_update(trials, demos)

    assert trainer.version == 0
    after = _state(trainer)
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert trainer._online_optimizer is None  # as a resume from version 0 would have it
    assert CheckpointStore(tmp_path / "checkpoints").versions() == [0]
    with (tmp_path / "metrics.csv").open(newline="") as f:
        online = [r for r in csv.DictReader(f) if r["phase"].startswith("online")]
    assert [r["phase"] for r in online] == ["online_refused"]


def test_after_a_refused_update_the_policy_still_samples_finite_actions(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), DIVERGING, tmp_path, init_checkpoint=bc_checkpoint)
    trials = _trials(trainer, 4)
    with pytest.raises(NonFiniteUpdateError):
        trainer.online_update(trials, demos)
    s = trainer.policy.sample(render("knob", np.random.default_rng(1)))
    assert np.isfinite([*s.grasp_offset, *s.params, s.log_prob_types, s.log_prob_continuous]).all()


def test_a_nan_gradient_is_refused_even_when_the_clip_is_on(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    config = TrainerConfig(bc_max_epochs=3, online_gradient_steps=2)  # the default clip of 1.0
    trainer = PolicyTrainer(tiny_policy_config(), config, tmp_path, init_checkpoint=bc_checkpoint)
    trials = _trials(trainer, 4)
    head = next(p for n, p in trainer.policy.network.named_parameters() if not n.startswith("encoder"))
    head.register_hook(lambda g: torch.full_like(g, float("nan")))

    with pytest.raises(NonFiniteUpdateError, match="non-finite gradients"):
        trainer.online_update(trials, demos)
    assert trainer.version == 0
    assert CheckpointStore(tmp_path / "checkpoints").versions() == [0]


def test_a_finite_update_after_a_refused_one_goes_on_from_the_previous_version(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), DIVERGING, tmp_path, init_checkpoint=bc_checkpoint)
    trials = _trials(trainer, 4)
    with pytest.raises(NonFiniteUpdateError):
        trainer.online_update(trials, demos)
    trainer.config = TrainerConfig(bc_max_epochs=3, online_gradient_steps=3)
    result = trainer.online_update(trials, demos)
    assert result.version == 1
    assert all(bool(torch.isfinite(v).all()) for v in trainer.policy.network.state_dict().values())
