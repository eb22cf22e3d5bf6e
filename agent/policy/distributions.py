"""The policy's two distributions as pure tensor functions: a categorical per primitive step and a
tanh-squashed diagonal Gaussian over actions in [-1, 1], with the exact change-of-variables log-density.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F  # noqa: N812 (the usual torch alias)

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
LOG_2 = math.log(2.0)


def categorical_log_prob_terms(logits: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """`log softmax(logits_i)[C_i]` per step; logits (B, N, K), index (B, N) -> (B, N)."""
    log_p = F.log_softmax(logits, dim=-1)  # log p_ik = l_ik - log sum_j exp l_ij
    return log_p.gather(-1, index.unsqueeze(-1)).squeeze(-1)


def categorical_log_prob(logits: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """`log pi_phi(C_1..N | I) = sum_i log softmax(logits_i)[C_i]`; logits (B, N, K), index (B, N) -> (B,)."""
    return categorical_log_prob_terms(logits, index).sum(dim=-1)


def categorical_sample(logits: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """One index per step from softmax(logits); logits (B, N, K) -> (B, N) int64."""
    probs = F.softmax(logits, dim=-1)
    flat = probs.reshape(-1, probs.shape[-1])
    return torch.multinomial(flat, 1, generator=generator).reshape(probs.shape[:-1])


def floored_probabilities(logits: torch.Tensor, floor: float) -> torch.Tensor:
    """`q = (1 - eps) softmax(logits) + eps / K` per step; (B, N, K) -> (B, N, K)."""
    if not 0.0 <= floor <= 1.0:
        raise ValueError(f"floor = {floor}: expected in [0, 1]")
    return (1.0 - floor) * F.softmax(logits, dim=-1) + floor / logits.shape[-1]  # q_ik


def floored_categorical_sample(
    logits: torch.Tensor, floor: float, generator: torch.Generator | None
) -> torch.Tensor:
    """One index per step from `q = (1 - eps) softmax(logits) + eps / K` (`floored_probabilities`);
    (B, N, K) -> (B, N) int64.

    The behaviour of a widened search: every type keeps probability at least eps / K, however sure
    softmax(logits) is. It draws from q, not from pi; eps = 0 is `categorical_sample`.
    """
    probs = floored_probabilities(logits, floor)
    flat = probs.reshape(-1, probs.shape[-1])
    return torch.multinomial(flat, 1, generator=generator).reshape(probs.shape[:-1])


def redrawn_away_from(
    types: torch.Tensor,
    probs: torch.Tensor,
    avoid: list[tuple[int, int]],
    probability: float,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """`types` (B, N) with each step k whose drawn type is t, for (k, t) in `avoid`, drawn again with
    `probability` from `probs` (B, N, K, the distribution it was drawn from) without t: q_j / sum_{i != t}
    q_i for j != t. The widened search's other type where one tripped in the iteration before."""
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"probability = {probability}: expected in [0, 1]")
    out = types.clone()
    if probability == 0.0:
        return out
    for step, kind in avoid:
        if step >= types.shape[1]:
            continue
        hit = out[:, step] == kind
        draw = torch.rand(hit.shape, generator=generator)
        redraw = hit & (draw < probability)
        if not bool(redraw.any()):
            continue
        others = probs[:, step, :].clone()
        others[:, kind] = 0.0
        fresh = torch.multinomial(others[redraw], 1, generator=generator).squeeze(-1)
        out[redraw, step] = fresh
    return out


def sign_flipped(
    values: torch.Tensor, probability: float | torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """`values` with each element's sign flipped with `probability` (independently; a tensor of
    `values`' shape gives each element its own); the widened search's other direction. A probability
    of 0 everywhere draws nothing and returns `values`."""
    p = torch.as_tensor(probability, dtype=values.dtype, device=values.device)
    if bool(((p < 0.0) | (p > 1.0)).any()):
        raise ValueError(f"probability = {probability}: expected in [0, 1]")
    if not bool((p > 0.0).any()):
        return values
    draw = torch.rand(values.shape, generator=generator, dtype=values.dtype, device=values.device)
    return torch.where(draw < p, -values, values)


def categorical_entropy(logits: torch.Tensor) -> torch.Tensor:
    """`H = -sum_i sum_k p_ik log p_ik` summed over steps; (B, N, K) -> (B,)."""
    log_p = F.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(dim=(-1, -2))


def gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Elementwise `log N(u; mu, sigma) = -(u - mu)^2 / (2 sigma^2) - log sigma - log sqrt(2 pi)`."""
    z = (u - mean) * torch.exp(-log_std)  # z = (u - mu) / sigma
    return -0.5 * z * z - log_std - LOG_SQRT_2PI


def tanh_log_abs_det_jacobian(u: torch.Tensor) -> torch.Tensor:
    """Elementwise `log |d tanh(u) / du| = log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`.

    The right-hand form is exact and stays finite where `1 - tanh(u)^2` underflows.
    """
    return 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))


def squashed_log_prob_from_pre_tanh(
    u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """`log p(a) = sum_d [log N(u_d; mu_d, sigma_d) - log(1 - tanh(u_d)^2)]` with `a = tanh(u)`; -> (B,)."""
    return (gaussian_log_prob(u, mean, log_std) - tanh_log_abs_det_jacobian(u)).sum(dim=-1)


def clipped_atanh(a: torch.Tensor, eps: float) -> torch.Tensor:
    """`u = atanh(clip(a, -1 + eps, 1 - eps))`: stored actions of exactly +-1 have no finite pre-image,
    so they are read as +-(1 - eps) (atanh(1 - 1e-3) = 3.8)."""
    bound = 1.0 - eps
    return torch.atanh(a.clamp(-bound, bound))


def squashed_log_prob(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, eps: float) -> torch.Tensor:
    """Log-density of actions `a` in [-1, 1]^D (B, D) under the tanh-squashed Gaussian; -> (B,)."""
    return squashed_log_prob_from_pre_tanh(clipped_atanh(a, eps), mean, log_std)


def squashed_log_prob_terms(
    a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, eps: float
) -> torch.Tensor:
    """`squashed_log_prob` per component (the Gaussian is diagonal, so they sum to it); -> (B, D)."""
    u = clipped_atanh(a, eps)
    return gaussian_log_prob(u, mean, log_std) - tanh_log_abs_det_jacobian(u)


def squashed_sample(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Draw `u = mu + sigma * eps_n`, `a = tanh(u)`; returns `(a, log p(a))` with the exact density of u."""
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    u = mean + torch.exp(log_std) * noise  # u ~ N(mu, sigma^2)
    return torch.tanh(u), squashed_log_prob_from_pre_tanh(u, mean, log_std)


def signed_log_prob_terms(
    c: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor, sign_logit: torch.Tensor, eps: float
) -> torch.Tensor:
    """Elementwise log-density of `c = s * sigmoid(u)` in [-1, 1] (B, M): a sign and a magnitude.

    `s = +1` with probability `w = sigmoid(z)`, else -1; `u ~ N(mu, sigma)`. With `m = |c|` (read as
    `clip(m, eps, 1 - eps)`, as a stored action of 0 or 1 has no finite pre-image) and `u = logit(m)`:
    `log p(c) = log P(s) + log N(u; mu, sigma) - log(m (1 - m))`, `log P(s) = logsigmoid(s z)`, and a
    c of exactly 0 counts as positive.
    """
    sign = torch.where(c < 0, -1.0, 1.0).to(c.dtype)
    m = c.abs().clamp(eps, 1.0 - eps)
    u = torch.log(m) - torch.log1p(-m)  # logit(m)
    log_jac = torch.log(m) + torch.log1p(-m)  # log |dm/du| = log(m (1 - m))
    return F.logsigmoid(sign * sign_logit) + gaussian_log_prob(u, mean, log_std) - log_jac


def signed_sample(
    mean: torch.Tensor, log_std: torch.Tensor, sign_logit: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """Draw `c = s * sigmoid(u)`: `s = +1` with probability `sigmoid(z)`, `u = mu + sigma * eps_n`."""
    draw = torch.rand(sign_logit.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    sign = torch.where(draw < torch.sigmoid(sign_logit), 1.0, -1.0).to(mean.dtype)
    noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
    return sign * torch.sigmoid(mean + torch.exp(log_std) * noise)
