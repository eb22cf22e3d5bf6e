"""A learnt sign per primitive parameter (`PolicyConfig.direction_heads`): its density is exact, the
update reads what sampling drew, greedy acts take the likelier sign, and BC's direction smoothing leaves
the other direction at its share."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.errors import DataError
from agent.policy import PolicyTrainer, TrainerConfig, read_checkpoint
from agent.policy.dataset import preprocess_image, trials_to_batch
from agent.policy.distributions import signed_log_prob_terms
from agent.policy.losses import smoothed_action_log_likelihood
from agent.policy.policy import Policy
from tests.policy.bandit import noisy_demos, online_trial, render, tiny_policy_config

pytestmark = pytest.mark.unit

SIGNED = dataclasses.replace(tiny_policy_config(), direction_heads=True)


def _density(c: np.ndarray, mean: float, std: float, sign_logit: float) -> np.ndarray:
    """p(c) of one signed parameter on a grid of c."""
    n = len(c)
    terms = signed_log_prob_terms(
        torch.tensor(c, dtype=torch.float64).reshape(n, 1),
        torch.full((n, 1), mean, dtype=torch.float64),
        torch.full((n, 1), math.log(std), dtype=torch.float64),
        torch.full((n, 1), sign_logit, dtype=torch.float64),
        1e-9,
    )
    return terms[:, 0].exp().numpy()


@pytest.mark.parametrize(("mean", "std", "sign_logit"), [(0.8, 0.5, 1.0), (-1.5, 0.9, -2.0), (0.0, 1.2, 0.3)])
def test_the_signed_density_integrates_to_one_with_the_sign_probability_below_zero(
    mean: float, std: float, sign_logit: float
) -> None:
    c = np.linspace(-1 + 1e-7, 1 - 1e-7, 400_001)
    p = _density(c, mean, std, sign_logit)
    assert float(np.trapezoid(p, c)) == pytest.approx(1.0, abs=2e-3)
    negative = float(np.trapezoid(np.where(c < 0, p, 0.0), c))
    assert negative == pytest.approx(1.0 / (1.0 + math.exp(sign_logit)), abs=2e-3)  # 1 - sigmoid(z)


def _set_head(policy: Policy, *, param_mean: float, sign_logit: float) -> None:
    """Make every parameter's magnitude mean `param_mean` (before its sigmoid) and its sign logit
    `sign_logit`, whatever the image (the conditional's last layer: zero weights, these biases)."""
    last = policy.network.conditional[-1]
    assert isinstance(last, torch.nn.Linear)
    n = policy.config.num_primitives
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        last.bias[3 : 3 + n] = param_mean
        last.bias[3 + n :] = sign_logit


def test_samples_take_the_other_direction_as_often_as_the_sign_says() -> None:
    policy = Policy(SIGNED, seed=3)
    _set_head(policy, param_mean=4.0, sign_logit=math.log(0.2 / 0.8))  # P(keep) = 0.2
    image = render("knob", np.random.default_rng(0))
    signs = np.array([np.sign(policy.sample(image).params) for _ in range(1500)])
    positive = float((signs > 0).mean())  # 3000 draws: sd 0.0073
    assert positive == pytest.approx(0.2, abs=0.03)


def test_greedy_acts_take_the_likelier_sign() -> None:
    policy = Policy(SIGNED, seed=0)
    image = render("knob", np.random.default_rng(0))
    magnitude = 1.0 / (1.0 + math.exp(-0.7))  # sigmoid(0.7), the magnitude's median
    _set_head(policy, param_mean=0.7, sign_logit=-0.1)
    assert policy.act_deterministic(image).params == pytest.approx((-magnitude,) * 2, abs=1e-6)
    _set_head(policy, param_mean=0.7, sign_logit=0.1)
    assert policy.act_deterministic(image).params == pytest.approx((magnitude,) * 2, abs=1e-6)


def test_the_update_reads_the_density_that_sampling_recorded(tmp_path: Path) -> None:
    trainer = PolicyTrainer(SIGNED, TrainerConfig(bc_max_epochs=3), tmp_path)
    trainer.train_bc(noisy_demos(np.random.default_rng(0), 3))
    rng = np.random.default_rng(1)
    trials, recorded = [], []
    for _ in range(8):
        image = render("knob", rng)
        s = trainer.policy.sample(image)
        recorded.append(s.log_prob_types + s.log_prob_continuous)
        trials.append(online_trial(image, s, 1.0))
    batch, _ = trials_to_batch(trials, SIGNED)
    with torch.no_grad():
        _, lp_types, lp_cont = trainer.policy.log_probs(batch)
    np.testing.assert_allclose((lp_types + lp_cont).numpy(), recorded, rtol=1e-4, atol=1e-4)


def test_direction_smoothing_weighs_each_parameter_and_its_mirror() -> None:
    lp = torch.tensor([[-1.0, -2.0, -3.0, -4.0, -5.0]])
    mirrored = torch.tensor([[-1.0, -2.0, -3.0, -14.0, -25.0]])
    got = smoothed_action_log_likelihood(lp, mirrored, 0.1, num_params=2)
    expected = -6.0 + 0.9 * (-4.0 - 5.0) + 0.1 * (-14.0 - 25.0)
    assert float(got[0]) == pytest.approx(expected)
    assert float(smoothed_action_log_likelihood(lp, None, 0.1, num_params=2)[0]) == pytest.approx(-15.0)


def _mirror_probability(trainer: PolicyTrainer, images: list[np.ndarray]) -> float:
    """Mean P(a parameter takes the other sign from its likelier one) over `images` and steps."""
    net = trainer.policy.network
    with torch.no_grad():
        batch = torch.stack([preprocess_image(i, None, trainer.policy_config) for i in images])
        features = net.features(batch)
        types = net.type_logits(features).argmax(-1)
        _, _, z = net.action_distribution(features, types)
    assert z is not None
    return float(torch.sigmoid(-z.abs()).mean())


@pytest.mark.slow
def test_bc_with_direction_smoothing_keeps_the_other_direction_near_its_share(tmp_path: Path) -> None:
    demos = noisy_demos(np.random.default_rng(0), per_category=10, noise=0.0)  # every sign consistent
    images = [d.image_rgb for d in demos]
    shares = {}
    for smoothing in (0.0, 0.1):
        config = TrainerConfig(seed=0, bc_direction_smoothing=smoothing)
        trainer = PolicyTrainer(SIGNED, config, tmp_path / str(smoothing))
        trainer.train_bc(demos)
        shares[smoothing] = _mirror_probability(trainer, images)
    # Unsmoothed, BC drives the other sign towards 0, where a success there would barely move it;
    # smoothed, it stays near the 10 % it was given.
    assert shares[0.1] == pytest.approx(0.1, abs=0.03), shares
    assert shares[0.0] < shares[0.1] / 2, shares


def test_a_checkpoint_from_before_the_learnt_sign_loads_and_a_mirrored_config_refuses_it(
    tmp_path: Path,
) -> None:
    config = tiny_policy_config()
    trainer = PolicyTrainer(config, TrainerConfig(bc_max_epochs=2), tmp_path / "run")
    path = trainer.train_bc(noisy_demos(np.random.default_rng(0), 2)).checkpoint
    payload = torch.load(path, map_location="cpu", weights_only=True)
    del payload["policy_config"]["direction_heads"]  # as every checkpoint written before it
    old = tmp_path / "policy-v00000.pt"
    torch.save(payload, old)  # no checksum file beside it: loaded on its inner digests
    assert read_checkpoint(old, config)["version"] == 0
    with pytest.raises(DataError, match="direction_heads: checkpoint False vs config True"):
        read_checkpoint(old, SIGNED)
