"""The learning objectives (system.md, Learning) as small pure functions over per-sample log-probabilities.

Every loss is a mean over its batch, so the online and offline terms are on the same scale whatever
the batch size; `finetune_loss` adds them with the weight alpha.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F  # noqa: N812 (the usual torch alias)

from agent.policy.objective_names import RewardBaseline as RewardBaseline  # noqa: PLC0414 (re-export)


def smoothed_type_log_likelihood(logits: torch.Tensor, types: torch.Tensor, smoothing: float) -> torch.Tensor:
    """Per-sample `sum_i [(1 - eps) log p(C_i) + eps * mean_k log p(k)]`; (B, N, K), (B, N) -> (B,).

    With `smoothing = 0` this is exactly `log pi_phi(C_1..N | I)`. A small eps keeps the classifier's
    logits finite after BC so sampling still tries the other primitive types during adaptation.
    """
    log_p = F.log_softmax(logits, dim=-1)
    observed = log_p.gather(-1, types.unsqueeze(-1)).squeeze(-1)  # log p(C_i)
    uniform = log_p.mean(dim=-1)  # (1/K) sum_k log p(k)
    return ((1.0 - smoothing) * observed + smoothing * uniform).sum(dim=-1)


def smoothed_action_log_likelihood(
    lp_dims: torch.Tensor, lp_dims_mirrored: torch.Tensor | None, smoothing: float, num_params: int
) -> torch.Tensor:
    """Per-sample `sum_grasp log p(g_d) + sum_i [(1 - eps) log p(c_i) + eps log p(-c_i)]`; (B, D) -> (B,).

    With a learnt sign per parameter (`PolicyConfig.direction_heads`), eps of each demo's weight goes
    to its mirror: BC's optimum leaves the other direction at probability eps (for a confident mean),
    not at zero, so a success there still has a gradient to follow. eps = 0 (or no mirror terms) is the
    plain `log pi_theta(g, c | C, I)`.
    """
    if lp_dims_mirrored is None or smoothing == 0.0:
        return lp_dims.sum(dim=-1)
    grasp = lp_dims[:, :-num_params].sum(dim=-1)
    params = (1.0 - smoothing) * lp_dims[:, -num_params:] + smoothing * lp_dims_mirrored[:, -num_params:]
    return grasp + params.sum(dim=-1)


def bc_loss(type_log_likelihood: torch.Tensor, continuous_log_prob: torch.Tensor) -> torch.Tensor:
    """`L_BC = -mean_j [log pi_phi(C^j | I^j) + log pi_theta(g^j, c^j | C^j, I^j)]` over the demos."""
    return -(type_log_likelihood + continuous_log_prob).mean()


def reinforce_loss(
    type_log_prob: torch.Tensor, continuous_log_prob: torch.Tensor, advantage: torch.Tensor
) -> torch.Tensor:
    """`L_online = -mean_j [(log pi_phi(C^j | I^j) + log pi_theta(g^j, c^j | C^j, I^j)) * R^j]`.

    Its gradient is the single-step REINFORCE estimate `-E[(grad log pi_phi + grad log pi_theta) R]`;
    `advantage` is R itself unless a baseline is chosen (`reward_advantage`), and carries no gradient.
    """
    return -((type_log_prob + continuous_log_prob) * advantage.detach()).mean()


def clipped_surrogate_loss(
    log_prob: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantage: torch.Tensor,
    *,
    clip_low: float | None,
    clip_high: float | None,
) -> torch.Tensor:
    """PPO's clipped surrogate, `L = -mean_j min(r_j A_j, clip(r_j, 1 - eps_lo, 1 + eps_hi) A_j)`, with
    `r_j = pi(a_j | I_j) / pi_old(a_j | I_j)` of the joint action (types, grasp offset, parameters); a
    side given as None is not clipped (`clip_high=None`: a success pulls as in plain REINFORCE).

    At r = 1 its gradient is REINFORCE's (`reinforce_loss`). A sample with A < 0 stops pushing once
    r < 1 - eps_lo, so a batch of safety trips lowers each sample's probability by about that factor
    instead of without bound; one with A > 0 stops pulling once r > 1 + eps_hi.
    """
    ratio = torch.exp(log_prob - old_log_prob.detach())  # r = pi / pi_old
    low = None if clip_low is None else 1.0 - clip_low
    high = None if clip_high is None else 1.0 + clip_high
    adv = advantage.detach()
    return -torch.minimum(ratio * adv, ratio.clamp(low, high) * adv).mean()


def success_imitation_loss(log_prob: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
    """-(1/|S|) sum_{i in S} log pi(a_i | I_i) over the online successes S = {i : R_i > 0}: their actions
    cloned, unclipped (self-imitation); 0 when there is none."""
    success = (reward > 0).to(log_prob.dtype)
    return -(log_prob * success).sum() / success.sum().clamp_min(1.0)


def finetune_loss(online_loss: torch.Tensor, offline_loss: torch.Tensor, alpha: float) -> torch.Tensor:
    """`L = L_online + alpha * L_offline` (online by REINFORCE, offline by BC)."""
    return online_loss + alpha * offline_loss


def reward_advantage(reward: torch.Tensor, baseline: RewardBaseline) -> torch.Tensor:
    """The weight of each online sample: `R` (the paper), `R - mean(R)`, or `(R - mean(R)) / std(R)`."""
    if baseline == "none":
        return reward
    centred = reward - reward.mean()  # A = R - b, b = mean_j R^j
    if baseline == "batch_mean":
        return centred
    std = reward.std(unbiased=False)
    return centred / std.clamp_min(1e-6)  # A = (R - b) / sigma_R (zero when every R is equal)
