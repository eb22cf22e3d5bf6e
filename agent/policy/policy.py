"""The policy as the robot runs it: images in, sampled primitive types, grasp offset and parameters out."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from agent.errors import DeviceError
from agent.policy.config import PolicyConfig
from agent.policy.dataset import Batch, preprocess_image
from agent.policy.distributions import (
    categorical_log_prob,
    categorical_log_prob_terms,
    categorical_sample,
    floored_categorical_sample,
    floored_probabilities,
    redrawn_away_from,
    sign_flipped,
    signed_log_prob_terms,
    signed_sample,
    squashed_log_prob_terms,
    squashed_sample,
)
from agent.policy.networks import PolicyNetwork, load_pretrained_encoder
from agent.types import NO_WIDENING, PrimitiveType, Widening

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class PolicySample:
    """One action `(C_1..N, g, c_1..N)` chosen from I_s, its log-probabilities and the policy version.

    Every action component lies in [-1, 1]. `log_prob_types` is `log pi_phi(C | I)` and
    `log_prob_continuous` is `log pi_theta(g, c | C, I)`, the density of the squashed Gaussian (with its
    log-det-Jacobian) at the returned action, read as the update reads a stored action (clipped to
    +-(1 - eps) before atanh). For |a| < 1 - eps that is the exact density of the drawn sample; a
    saturated draw (a mean far outside [-3.8, 3.8]) would otherwise report the Jacobian of a pre-tanh
    value the record cannot hold (+196 recorded vs -3482 in the update, for a mean of 60).
    """

    types: tuple[PrimitiveType, ...]
    grasp_offset: tuple[float, float, float]
    params: tuple[float, ...]
    log_prob_types: float
    log_prob_continuous: float
    policy_version: int

    @property
    def log_prob(self) -> float:
        return self.log_prob_types + self.log_prob_continuous


def _flip_probabilities(types: torch.Tensor, params: torch.Tensor, widen: Widening) -> torch.Tensor:
    """Each drawn parameter's flip probability (B, N): `widen.tripped_flip` where its (step, type,
    sign) is one that a trip cut short in the iteration before, else `widen.sign_flip`."""
    probability = torch.full_like(params, widen.sign_flip)
    for step, kind, sign in widen.tripped:
        if step >= params.shape[1]:
            continue
        same = (types[:, step] == int(kind)) & (torch.sign(params[:, step]) == sign)
        probability[:, step] = torch.where(same, widen.tripped_flip, probability[:, step])
    return probability


def set_torch_threads(config: PolicyConfig) -> None:
    """torch's intra-op and inter-op thread counts from `config`.

    torch takes the inter-op count only once per process, before any inter-op work: a later, different
    request (a second policy config in one process) is logged and the process keeps the first.
    """
    torch.set_num_threads(config.num_threads)
    if torch.get_num_interop_threads() == config.num_interop_threads:
        return
    try:
        torch.set_num_interop_threads(config.num_interop_threads)
    except RuntimeError as err:
        log.warning(
            "torch inter-op threads stay at %d, not num_interop_threads = %d: %s",
            torch.get_num_interop_threads(),
            config.num_interop_threads,
            err,
        )


class Policy:
    """pi_phi and pi_theta on the configured device, in eval mode for acting.

    `config.num_threads` and `num_interop_threads` are applied on construction (process-wide; see
    `set_torch_threads`).
    """

    def __init__(self, config: PolicyConfig, *, seed: int = 0, load_pretrained: bool = True) -> None:
        set_torch_threads(config)
        self.config = config
        self.device = torch.device(config.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise DeviceError("policy device is 'cuda' but torch sees no CUDA device")
        torch.manual_seed(seed)
        self.network = PolicyNetwork(config)
        if load_pretrained and config.pretrained_encoder_path is not None:
            load_pretrained_encoder(self.network.encoder, config.pretrained_encoder_path)
        self.network.to(self.device).eval()
        self.version = -1  # -1: not trained yet; 0: the BC checkpoint; k: after k online updates
        self._generator = torch.Generator().manual_seed(seed)

    # --- acting ---------------------------------------------------------------------------------------

    @torch.no_grad()
    def sample(
        self,
        image_rgb: npt.NDArray[np.uint8],
        image_depth_m: npt.NDArray[np.float32] | None = None,
        *,
        seed: int | None = None,
        widen: Widening = NO_WIDENING,
    ) -> PolicySample:
        """Sample `C ~ pi_phi(. | I)`, then `(g, c) ~ pi_theta(. | I, C)`. `seed` makes this one draw
        reproducible (e.g. per trial, for a resumed run); without it the policy's own stream is used.

        `widen` reaches beyond pi (the loop's widened search, `Widening`): each step's type from
        `(1 - eps) pi_phi + eps / K`, each parameter's sign flipped with probability p once drawn, and
        the grasp offset's lateral component with its own. The log-probabilities returned stay pi's,
        the policy's own, at the action drawn."""
        generator = self._generator if seed is None else torch.Generator().manual_seed(seed)
        features = self._features(image_rgb, image_depth_m)
        logits = self.network.type_logits(features).cpu()
        if widen.type_floor > 0.0:
            types = floored_categorical_sample(logits, widen.type_floor, generator)
        else:  # the paper's draw, kept apart so that seeded runs without a floor stay as they were
            types = categorical_sample(logits, generator)
        if widen.avoids_tripped_types:  # a type a trip cut short at that step: another, likelier
            q = floored_probabilities(logits, widen.type_floor)  # what the types were drawn from
            # one redraw per (step, type): a type that tripped with both signs is one entry, not two
            avoid = list(dict.fromkeys((step, int(kind)) for step, kind, _ in widen.tripped))
            types = redrawn_away_from(types, q, avoid, widen.tripped_type_avoid, generator)
        mean, log_std, sign_logit = self.network.action_distribution(features, types.to(self.device))
        mean, log_std = mean.cpu(), log_std.cpu()
        actions, _ = squashed_sample(mean, log_std, generator)
        if sign_logit is not None:  # each parameter as a drawn sign times a magnitude
            params = signed_sample(mean[:, 3:], log_std[:, 3:], sign_logit.cpu(), generator)
            actions = torch.cat([actions[:, :3], params], dim=1)
            sign_logit = sign_logit.cpu()
        if widen.sign_flip > 0.0 or widen.flips_tripped:  # the primitives' directions; a direction that
            # tripped in the iteration before is flipped likelier
            params = sign_flipped(
                actions[:, 3:], _flip_probabilities(types, actions[:, 3:], widen), generator
            )
            actions = torch.cat([actions[:, :3], params], dim=1)
        if widen.grasp_lateral_flip > 0.0:  # the handle's other end: y negated, depth and height kept
            lateral = sign_flipped(actions[:, 1:2], widen.grasp_lateral_flip, generator)
            actions = torch.cat([actions[:, :1], lateral, actions[:, 2:]], dim=1)
        log_prob_continuous = self._continuous_log_prob_terms(actions, mean, log_std, sign_logit).sum(dim=-1)
        log_prob_types = categorical_log_prob(logits, types)
        return self._result(types, actions, log_prob_types, log_prob_continuous)

    @torch.no_grad()
    def act_deterministic(
        self, image_rgb: npt.NDArray[np.uint8], image_depth_m: npt.NDArray[np.float32] | None = None
    ) -> PolicySample:
        """The mode of each step's type, `tanh(mean)` (a learnt sign: the likelier sign times
        `sigmoid(mean)`), for evaluation without exploration."""
        features = self._features(image_rgb, image_depth_m)
        logits = self.network.type_logits(features).cpu()
        types = logits.argmax(dim=-1)
        mean, log_std, sign_logit = self.network.action_distribution(features, types.to(self.device))
        mean, log_std = mean.cpu(), log_std.cpu()
        actions = torch.tanh(mean)
        if sign_logit is not None:  # the likelier sign times the magnitude's median
            sign_logit = sign_logit.cpu()
            signs = torch.where(sign_logit >= 0, 1.0, -1.0)
            actions = torch.cat([actions[:, :3], signs * torch.sigmoid(mean[:, 3:])], dim=1)
        log_prob = self._continuous_log_prob_terms(actions, mean, log_std, sign_logit).sum(dim=-1)
        return self._result(types, actions, categorical_log_prob(logits, types), log_prob)

    def _continuous_log_prob_terms(
        self,
        actions: torch.Tensor,
        mean: torch.Tensor,
        log_std: torch.Tensor,
        sign_logit: torch.Tensor | None,
    ) -> torch.Tensor:
        """`log pi_theta` per action component (B, 3 + N): the squashed Gaussian's, or with a learnt
        sign its grasp offset's and each parameter's sign and magnitude (`signed_log_prob_terms`)."""
        eps = self.config.action_clip_eps
        if sign_logit is None:
            return squashed_log_prob_terms(actions, mean, log_std, eps)
        grasp = squashed_log_prob_terms(actions[:, :3], mean[:, :3], log_std[:, :3], eps)
        params = signed_log_prob_terms(actions[:, 3:], mean[:, 3:], log_std[:, 3:], sign_logit, eps)
        return torch.cat([grasp, params], dim=1)

    def _features(
        self, image_rgb: npt.NDArray[np.uint8], image_depth_m: npt.NDArray[np.float32] | None
    ) -> torch.Tensor:
        self.network.eval()
        image = preprocess_image(image_rgb, image_depth_m, self.config).unsqueeze(0).to(self.device)
        return self.network.features(image)

    def _result(
        self,
        types: torch.Tensor,
        actions: torch.Tensor,
        lp_types: torch.Tensor,
        lp_cont: torch.Tensor,
    ) -> PolicySample:
        a = [float(v) for v in actions[0].tolist()]
        return PolicySample(
            types=tuple(PrimitiveType(int(t)) for t in types[0].tolist()),
            grasp_offset=(a[0], a[1], a[2]),
            params=tuple(a[3:]),
            log_prob_types=float(lp_types[0]),
            log_prob_continuous=float(lp_cont[0]),
            policy_version=self.version,
        )

    # --- learning ---------------------------------------------------------------------------------------

    def log_probs(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`(type logits (B, N, K), log pi_phi(C | I) (B,), log pi_theta(g, c | C, I) (B,))`."""
        logits, lp_steps, lp_dims = self.log_prob_terms(batch)
        return logits, lp_steps.sum(dim=-1), lp_dims.sum(dim=-1)

    def log_prob_terms(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`log_probs` before the sums: type logits (B, N, K), `log p(C_i | I)` per step (B, N), and the
        squashed Gaussian's log-density per action component (B, 3 + N)."""
        logits, lp_steps, lp_dims, _ = self.log_prob_terms_with_mirror(batch, mirror=False)
        return logits, lp_steps, lp_dims

    def log_prob_terms_with_mirror(
        self, batch: Batch, *, mirror: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """`log_prob_terms`, and with `mirror` the per-component log-density of each action with every
        parameter's sign flipped (B, 3 + N), from the same forward pass (BC's direction smoothing)."""
        images = batch.images.to(self.device)
        types = batch.types.to(self.device)
        features = self.network.features(images)
        logits = self.network.type_logits(features)
        mean, log_std, sign_logit = self.network.action_distribution(features, types)
        actions = batch.actions.to(self.device)
        lp_dims = self._continuous_log_prob_terms(actions, mean, log_std, sign_logit)
        mirrored = None
        if mirror:
            flipped = torch.cat([actions[:, :3], -actions[:, 3:]], dim=1)
            mirrored = self._continuous_log_prob_terms(flipped, mean, log_std, sign_logit)
        return logits, categorical_log_prob_terms(logits, types), lp_dims, mirrored

    def distribution(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`(type logits (B, N, K), pre-tanh mean (B, D), log-std (B, D))` of pi on the batch's images,
        the Gaussian conditioned on the batch's types."""
        features = self.network.features(batch.images.to(self.device))
        mean, log_std, _ = self.network.action_distribution(features, batch.types.to(self.device))
        return self.network.type_logits(features), mean, log_std

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.network.parameters())
