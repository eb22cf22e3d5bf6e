"""The squashed Gaussian and categorical log-probabilities against independent numerical references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agent.policy.distributions import (
    categorical_log_prob,
    categorical_log_prob_terms,
    clipped_atanh,
    floored_categorical_sample,
    redrawn_away_from,
    sign_flipped,
    squashed_log_prob,
    squashed_log_prob_terms,
    squashed_sample,
    tanh_log_abs_det_jacobian,
)

pytestmark = pytest.mark.unit


def _normal_cdf(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


@pytest.mark.parametrize(("mu", "sigma"), [(0.0, 1.0), (0.7, 0.3), (-1.5, 0.8)])
def test_squashed_density_matches_the_derivative_of_its_cdf(mu: float, sigma: float) -> None:
    # P(tanh(u) <= x) = Phi((atanh(x) - mu) / sigma); its numerical derivative is the density of a.
    xs = np.linspace(-0.95, 0.95, 39)
    h = 1e-5
    reference = [
        (_normal_cdf((math.atanh(x + h) - mu) / sigma) - _normal_cdf((math.atanh(x - h) - mu) / sigma))
        / (2 * h)
        for x in xs
    ]
    a = torch.tensor(xs, dtype=torch.float64).unsqueeze(-1)
    mean = torch.full_like(a, mu)
    log_std = torch.full_like(a, math.log(sigma))
    density = squashed_log_prob(a, mean, log_std, eps=1e-6).exp().numpy()
    np.testing.assert_allclose(density, reference, rtol=1e-5, atol=1e-8)


def test_squashed_density_integrates_to_one() -> None:
    a = torch.linspace(-1 + 1e-7, 1 - 1e-7, 200_001, dtype=torch.float64).unsqueeze(-1)
    density = squashed_log_prob(a, torch.full_like(a, 0.3), torch.full_like(a, math.log(0.5)), 1e-9).exp()
    assert torch.trapezoid(density.squeeze(-1), a.squeeze(-1)).item() == pytest.approx(1.0, abs=1e-4)


def test_samples_follow_the_density_histogram() -> None:
    generator = torch.Generator().manual_seed(0)
    mean = torch.full((200_000, 1), -0.4, dtype=torch.float64)
    log_std = torch.full_like(mean, math.log(0.7))
    a, _ = squashed_sample(mean, log_std, generator)
    counts, edges = np.histogram(a.numpy(), bins=20, range=(-0.9, 0.9))
    centres = torch.tensor((edges[:-1] + edges[1:]) / 2, dtype=torch.float64).unsqueeze(-1)
    density = squashed_log_prob(
        centres, torch.full_like(centres, -0.4), torch.full_like(centres, math.log(0.7)), 1e-6
    )
    expected = density.exp().numpy() * (edges[1] - edges[0]) * len(a)
    np.testing.assert_allclose(counts, expected, rtol=0.05)


def test_sampled_log_prob_equals_the_density_of_the_returned_action() -> None:
    generator = torch.Generator().manual_seed(1)
    mean = torch.tensor([[0.2, -1.0, 0.5]], dtype=torch.float64)
    log_std = torch.tensor([[-0.5, 0.0, -1.0]], dtype=torch.float64)
    a, log_p = squashed_sample(mean, log_std, generator)
    assert log_p.item() == pytest.approx(squashed_log_prob(a, mean, log_std, 1e-9).item(), rel=1e-9)


def test_log_det_jacobian_stays_finite_where_tanh_saturates() -> None:
    u = torch.tensor([0.0, 5.0, 30.0, -30.0], dtype=torch.float64)
    expected_small = torch.log(1 - torch.tanh(u[:2]) ** 2)
    got = tanh_log_abs_det_jacobian(u)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got[:2], expected_small)


def test_stored_actions_of_plus_minus_one_are_clipped_before_atanh() -> None:
    u = clipped_atanh(torch.tensor([-1.0, 1.0, 0.5]), eps=1e-3)
    assert torch.isfinite(u).all()
    assert u[1].item() == pytest.approx(math.atanh(1 - 1e-3), rel=1e-5)


def test_categorical_log_prob_sums_the_steps() -> None:
    logits = torch.tensor([[[1.0, 2.0, 0.0], [0.0, 0.0, 3.0]]])
    types = torch.tensor([[1, 2]])
    p0 = math.exp(2) / (math.exp(1) + math.exp(2) + 1)
    p1 = math.exp(3) / (2 + math.exp(3))
    assert categorical_log_prob(logits, types).item() == pytest.approx(math.log(p0) + math.log(p1), rel=1e-6)


def test_the_per_term_log_probabilities_sum_to_the_totals() -> None:
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn((4, 2, 3), generator=gen)
    index = torch.randint(0, 3, (4, 2), generator=gen)
    terms = categorical_log_prob_terms(logits, index)
    assert terms.shape == (4, 2)
    assert torch.allclose(terms.sum(dim=-1), categorical_log_prob(logits, index))
    assert torch.allclose(
        terms[:, 1], torch.log_softmax(logits[:, 1], -1).gather(-1, index[:, 1:]).squeeze(-1)
    )
    a = torch.rand((4, 5), generator=gen) * 2 - 1
    mean, log_std = torch.randn((4, 5), generator=gen), torch.randn((4, 5), generator=gen) * 0.3
    dims = squashed_log_prob_terms(a, mean, log_std, 1e-3)
    assert dims.shape == (4, 5)
    assert torch.allclose(dims.sum(dim=-1), squashed_log_prob(a, mean, log_std, 1e-3))


def test_a_floored_draw_keeps_every_type_at_least_eps_over_k() -> None:
    # softmax puts 1 - 2e-9 on type 2; with eps = 0.3 each other type is drawn at 0.1
    logits = torch.tensor([[[-10.0, -10.0, 10.0]]]).expand(30000, 1, 3)
    draws = floored_categorical_sample(logits, 0.3, torch.Generator().manual_seed(0)).flatten()
    shares = torch.bincount(draws, minlength=3).double() / draws.numel()
    assert shares.tolist() == pytest.approx([0.1, 0.1, 0.8], abs=0.01)


def test_a_floor_of_zero_draws_as_the_categorical_and_a_bad_floor_is_refused() -> None:
    logits = torch.tensor([[[0.0, 2.0, -1.0]]]).expand(20000, 2, 3)
    draws = floored_categorical_sample(logits, 0.0, torch.Generator().manual_seed(1)).flatten()
    shares = torch.bincount(draws, minlength=3).double() / draws.numel()
    assert shares.tolist() == pytest.approx(torch.softmax(logits[0, 0], -1).tolist(), abs=0.01)
    with pytest.raises(ValueError, match="floor"):
        floored_categorical_sample(logits, 1.5, None)


def test_a_sign_flip_keeps_magnitudes_and_flips_about_its_share() -> None:
    values = torch.linspace(0.1, 0.9, 9).repeat(2000, 1)
    flipped = sign_flipped(values, 0.25, torch.Generator().manual_seed(2))
    assert torch.equal(flipped.abs(), values)
    assert float((flipped < 0).double().mean()) == pytest.approx(0.25, abs=0.01)
    assert sign_flipped(values, 0.0, None) is values
    with pytest.raises(ValueError, match="probability"):
        sign_flipped(values, 1.5, None)


def test_a_redraw_away_from_a_tripped_type_takes_the_others_in_their_proportions() -> None:
    # Step 0 drew type 2 everywhere; q = (0.2, 0.6, 0.2): redrawn, types 0 and 1 come 1 : 3.
    probs = torch.tensor([[[0.2, 0.6, 0.2], [0.1, 0.1, 0.8]]]).expand(20000, 2, 3)
    types = torch.full((20000, 2), 2, dtype=torch.int64)
    out = redrawn_away_from(types, probs, [(0, 2), (5, 0)], 1.0, torch.Generator().manual_seed(3))
    assert torch.equal(out[:, 1], types[:, 1])  # the other step, and a step past N, untouched
    shares = torch.bincount(out[:, 0], minlength=3).double() / 20000
    assert shares.tolist() == pytest.approx([0.25, 0.75, 0.0], abs=0.01)
    some = redrawn_away_from(types, probs, [(0, 2)], 0.4, torch.Generator().manual_seed(4))
    assert float((some[:, 0] != 2).double().mean()) == pytest.approx(0.4, abs=0.01)
    assert torch.equal(redrawn_away_from(types, probs, [(0, 2)], 0.0, None), types)
    with pytest.raises(ValueError, match="probability"):
        redrawn_away_from(types, probs, [(0, 2)], 1.5, None)
