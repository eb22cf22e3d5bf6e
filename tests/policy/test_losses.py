"""The REINFORCE, BC and fine-tuning losses against hand-computed values and gradients."""

from __future__ import annotations

import math

import pytest
import torch

from agent.policy.distributions import categorical_log_prob, squashed_log_prob
from agent.policy.losses import (
    bc_loss,
    clipped_surrogate_loss,
    finetune_loss,
    reinforce_loss,
    reward_advantage,
    smoothed_type_log_likelihood,
    success_imitation_loss,
)

pytestmark = pytest.mark.unit


def test_reinforce_gradient_matches_the_hand_computed_gradient() -> None:
    # A tiny policy without inputs: logits l (1 step, 3 types), a 1-D mean mu and log-std s.
    logits = torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64, requires_grad=True)
    mu = torch.tensor([0.4], dtype=torch.float64, requires_grad=True)
    s = torch.tensor([-0.3], dtype=torch.float64, requires_grad=True)
    types = torch.tensor([[2], [0]])
    actions = torch.tensor([[0.6], [-0.2]], dtype=torch.float64)
    rewards = torch.tensor([1.0, -1.0], dtype=torch.float64)
    batch_logits = logits.unsqueeze(0).expand(2, 1, 3)
    log_pi_phi = categorical_log_prob(batch_logits, types)
    log_pi_theta = squashed_log_prob(actions, mu.expand(2, 1), s.expand(2, 1), eps=1e-6)
    reinforce_loss(log_pi_phi, log_pi_theta, rewards).backward()  # type: ignore[no-untyped-call]

    # By hand: d/dl log softmax(l)[k] = onehot(k) - p; d/dmu log N(u) = (u - mu) / sigma^2;
    # d/ds log N(u) = (u - mu)^2 / sigma^2 - 1 (the tanh Jacobian does not depend on mu, s).
    p = torch.softmax(logits.detach(), -1)[0]
    sigma = math.exp(-0.3)
    grad_l = torch.zeros(3, dtype=torch.float64)
    grad_mu = 0.0
    grad_s = 0.0
    for k, a, r in zip(types[:, 0].tolist(), actions[:, 0].tolist(), rewards.tolist(), strict=True):
        u = math.atanh(a)
        grad_l += -r * (torch.nn.functional.one_hot(torch.tensor(k), 3).double() - p) / 2
        grad_mu += -r * (u - 0.4) / sigma**2 / 2
        grad_s += -r * ((u - 0.4) ** 2 / sigma**2 - 1) / 2
    assert logits.grad is not None
    assert mu.grad is not None
    assert s.grad is not None
    torch.testing.assert_close(logits.grad[0], grad_l)
    assert mu.grad.item() == pytest.approx(grad_mu, rel=1e-9)
    assert s.grad.item() == pytest.approx(grad_s, rel=1e-9)


def test_reinforce_loss_value_is_minus_mean_log_prob_times_reward() -> None:
    loss = reinforce_loss(torch.tensor([-1.0, -2.0]), torch.tensor([0.5, -1.0]), torch.tensor([1.0, -1.0]))
    assert loss.item() == pytest.approx(-((-0.5) * 1 + (-3.0) * -1) / 2)


def test_zero_reward_gives_no_gradient() -> None:
    x = torch.tensor([0.3], requires_grad=True)
    reinforce_loss(x * 2, x * 3, torch.tensor([0.0])).backward()  # type: ignore[no-untyped-call]
    assert x.grad is not None
    assert x.grad.item() == 0.0


def test_clipped_surrogate_at_ratio_one_has_the_reinforce_gradient() -> None:
    log_prob = torch.tensor([-1.0, 0.5, -2.0], requires_grad=True)
    reward = torch.tensor([1.0, -1.0, 0.0])
    clipped_surrogate_loss(log_prob, log_prob.detach(), reward, clip_low=0.2, clip_high=0.2).backward()  # type: ignore[no-untyped-call]
    reference = log_prob.detach().clone().requires_grad_(True)
    reinforce_loss(reference, torch.zeros(3), reward).backward()  # type: ignore[no-untyped-call]
    assert log_prob.grad is not None
    assert reference.grad is not None
    torch.testing.assert_close(log_prob.grad, reference.grad)  # d/dlp (r A) = r A = A at r = 1


@pytest.mark.parametrize(
    ("log_ratio", "advantage", "pulls"),
    [
        (math.log(0.7), -1.0, False),  # already lowered past 1 - eps: a trip stops pushing
        (math.log(0.9), -1.0, True),  # inside the clip range: still pushed down
        (math.log(1.3), 1.0, False),  # raised past 1 + eps: a success stops pulling
        (math.log(1.3), -1.0, True),  # a bad sample made more likely is always pushed back
        (math.log(0.7), 1.0, True),  # a good sample made less likely is always pulled back
    ],
)
def test_clipped_surrogate_stops_a_sample_once_its_ratio_leaves_the_range(
    log_ratio: float, advantage: float, pulls: bool
) -> None:
    log_prob = torch.tensor([log_ratio], requires_grad=True)
    loss = clipped_surrogate_loss(
        log_prob, torch.zeros(1), torch.tensor([advantage]), clip_low=0.2, clip_high=0.2
    )
    loss.backward()  # type: ignore[no-untyped-call]
    assert log_prob.grad is not None
    expected = -advantage * math.exp(log_ratio) if pulls else 0.0  # d/dlp of -r A is -r A
    assert log_prob.grad.item() == pytest.approx(expected)
    # the value is -min(r A, clip(r) A)
    r = math.exp(log_ratio)
    assert loss.item() == pytest.approx(-min(r * advantage, min(max(r, 0.8), 1.2) * advantage))


def test_an_unclipped_side_pulls_as_plain_reinforce_does() -> None:
    log_prob = torch.tensor([math.log(3.0), math.log(0.1)], requires_grad=True)
    advantage = torch.tensor([1.0, -1.0])
    clipped_surrogate_loss(log_prob, torch.zeros(2), advantage, clip_low=0.5, clip_high=None).backward()  # type: ignore[no-untyped-call]
    assert log_prob.grad is not None
    # r = 3 with A = +1 still pulls (-r A / 2); r = 0.1 < 1 - 0.5 with A = -1 has stopped
    torch.testing.assert_close(log_prob.grad, torch.tensor([-1.5, 0.0]))


def test_bc_loss_is_minus_the_mean_of_both_log_likelihood_terms() -> None:
    loss = bc_loss(torch.tensor([-1.0, -3.0]), torch.tensor([2.0, 0.0]))
    assert loss.item() == pytest.approx(-((-1.0 + 2.0) + (-3.0 + 0.0)) / 2)


def test_finetune_loss_weights_the_offline_term_by_alpha() -> None:
    assert finetune_loss(torch.tensor(2.0), torch.tensor(3.0), alpha=0.5).item() == pytest.approx(3.5)


def test_label_smoothing_zero_is_the_plain_log_likelihood() -> None:
    logits = torch.randn(4, 2, 3, generator=torch.Generator().manual_seed(0))
    types = torch.tensor([[0, 1], [2, 2], [1, 0], [0, 0]])
    torch.testing.assert_close(
        smoothed_type_log_likelihood(logits, types, 0.0), categorical_log_prob(logits, types)
    )


def test_reward_baseline_is_off_by_default_and_centres_when_chosen() -> None:
    r = torch.tensor([1.0, 0.0, 0.0, -1.0, 1.0])
    torch.testing.assert_close(reward_advantage(r, "none"), r)
    torch.testing.assert_close(reward_advantage(r, "batch_mean"), r - 0.2)
    normalised = reward_advantage(r, "batch_normalise")
    assert normalised.mean().item() == pytest.approx(0.0, abs=1e-6)
    assert normalised.std(unbiased=False).item() == pytest.approx(1.0, rel=1e-5)
    torch.testing.assert_close(reward_advantage(torch.ones(3), "batch_normalise"), torch.zeros(3))


def test_success_imitation_is_minus_the_mean_log_prob_of_the_successes_only() -> None:
    log_prob = torch.tensor([-1.0, -2.0, -4.0, -8.0], requires_grad=True)
    reward = torch.tensor([1.0, 0.0, 1.0, -1.0])
    loss = success_imitation_loss(log_prob, reward)
    assert loss.item() == pytest.approx(2.5)  # -(-1 - 4) / 2
    loss.backward()  # type: ignore[no-untyped-call]
    assert log_prob.grad is not None
    assert log_prob.grad.tolist() == pytest.approx([-0.5, 0.0, -0.5, 0.0])
    assert success_imitation_loss(log_prob, torch.zeros(4)).item() == 0.0  # no success: nothing to clone
