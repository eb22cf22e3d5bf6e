"""Exploration that widens while an object keeps failing: what a scale does to a draw, and when the
trainer grows it, resets it and keeps it across a restart."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.episodes import Episode
from agent.policy import OnlineTrial, Policy, PolicyTrainer, TrainerConfig
from agent.policy.dataset import Batch, preprocess_image
from agent.types import PrimitiveType
from tests.policy.bandit import render, tiny_policy_config

pytestmark = pytest.mark.unit

FAST = TrainerConfig(bc_max_epochs=3, online_gradient_steps=2, explore_growth=1.5, explore_max_scale=2.0)


def _standard_scores(policy: Policy, scale: float, draws: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(z of the grasp components, z of the primitive parameters) of `draws` samples, each against
    the unwidened Gaussian of the types it drew: z = (atanh(a) - mu) / sigma."""
    image = render("knob", np.random.default_rng(0))
    samples = [policy.sample(image, seed=i, exploration_scale=scale) for i in range(draws)]
    actions = torch.tensor([[*s.grasp_offset, *s.params] for s in samples])
    types = torch.tensor([[int(t) for t in s.types] for s in samples])
    images = preprocess_image(image, None, policy.config).unsqueeze(0).expand(draws, -1, -1, -1)
    with torch.no_grad():
        _, mean, log_std = policy.distribution(Batch(images=images, types=types, actions=actions))
    z = (torch.atanh(actions.clamp(-0.999999, 0.999999)) - mean) / log_std.exp()
    return z[:, :3], z[:, 3:]


def test_a_scale_widens_the_primitive_parameters_and_leaves_the_grasp_offset_alone() -> None:
    policy = Policy(tiny_policy_config(), seed=0)
    grasp_1, params_1 = _standard_scores(policy, 1.0, 400)
    grasp_2, params_2 = _standard_scores(policy, 2.0, 400)
    assert float(params_1.std()) == pytest.approx(1.0, abs=0.1)
    assert float(params_2.std()) == pytest.approx(2.0, abs=0.2)  # sigma_c * s
    assert float(grasp_2.std()) == pytest.approx(float(grasp_1.std()), abs=0.1)


def test_the_recorded_log_probability_is_that_of_the_tempered_types() -> None:
    policy = Policy(tiny_policy_config(), seed=0)
    image = render("drawer", np.random.default_rng(1))
    sample = policy.sample(image, seed=3, exploration_scale=3.0)
    assert sample.exploration_scale == 3.0
    with torch.no_grad():
        features = policy.network.features(preprocess_image(image, None, policy.config).unsqueeze(0))
        log_p = torch.log_softmax(policy.network.type_logits(features) / 3.0, dim=-1)[0]
    expected = sum(float(log_p[i, int(t)]) for i, t in enumerate(sample.types))
    assert sample.log_prob_types == pytest.approx(expected, abs=1e-5)
    with pytest.raises(ValueError, match="exploration_scale"):
        policy.sample(image, exploration_scale=0.5)


def _batch(reward: float) -> list[OnlineTrial]:
    image = render("lever", np.random.default_rng(2))
    return [
        OnlineTrial(
            image_rgb=image,
            image_depth_m=None,
            types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
            grasp_offset=(0.0, 0.1, -0.1),
            params=(0.5, -0.5 + 0.1 * i),
            reward=reward if i == 0 else min(reward, 0.0),
        )
        for i in range(3)
    ]


def test_the_scale_grows_while_updates_fail_is_capped_and_resets_on_a_success(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    config = dataclasses.replace(FAST, online_skip_without_signal=True)
    trainer = PolicyTrainer(tiny_policy_config(), config, tmp_path, init_checkpoint=bc_checkpoint)
    assert trainer.exploration_scale == 1.0
    scales = []
    for reward in (-1.0, 0.0, -1.0, 1.0, 0.0):  # the second update is skipped (every R = 0): still a failure
        trainer.online_update(_batch(reward), demos)
        scales.append(trainer.exploration_scale)
    assert scales == [1.5, 2.0, 2.0, 1.0, 1.5]  # 1.5, 1.5^2 = 2.25 capped at 2, ..., a success, 1.5
    image = render("lever", np.random.default_rng(3))
    assert trainer.sample(image, seed=0).exploration_scale == 1.5


def test_the_scale_is_part_of_the_checkpoint(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), FAST, tmp_path, init_checkpoint=bc_checkpoint)
    trainer.online_update(_batch(-1.0), demos)
    trainer.online_update(_batch(-1.0), demos)
    resumed = PolicyTrainer(tiny_policy_config(), FAST, tmp_path)
    assert resumed.version == 2
    assert resumed.exploration_scale == 2.0
    resumed.restore(resumed.store.path(1))  # an earlier version brings back its own scale
    assert resumed.exploration_scale == 1.5


def test_exploration_is_off_by_default_and_validated(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    config = dataclasses.replace(FAST, explore_growth=TrainerConfig().explore_growth)
    trainer = PolicyTrainer(tiny_policy_config(), config, tmp_path, init_checkpoint=bc_checkpoint)
    trainer.online_update(_batch(-1.0), demos)
    assert trainer.exploration_scale == 1.0
    for name in ("explore_growth", "explore_max_scale"):
        with pytest.raises(ValueError, match=name):
            TrainerConfig(**{name: 0.9})  # type: ignore[arg-type]
