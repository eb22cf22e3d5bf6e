"""The networks: a compact image encoder shared by pi_phi (types) and pi_theta (grasp offset, params)."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 (the usual torch alias)

from agent.errors import DataError
from agent.policy.config import PolicyConfig
from agent.types import PrimitiveType

log = logging.getLogger(__name__)

NUM_TYPES = len(PrimitiveType)


class ImageEncoder(nn.Module):
    """Stride-2 convolutions, average pooling to a small grid (keeps coarse position), a linear map."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = config.in_channels
        for i, out in enumerate(config.encoder_channels):
            kernel = 5 if i == 0 else 3
            layers += [nn.Conv2d(width, out, kernel, stride=2, padding=kernel // 2), nn.ReLU()]
            width = out
        self.conv = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(config.encoder_pool_cells)
        self.project = nn.Linear(width * config.encoder_pool_cells**2, config.feature_dim)
        self.norm = nn.LayerNorm(config.feature_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) in [0, 1] -> (B, feature_dim)."""
        x = self.pool(self.conv(images)).flatten(1)
        return F.relu(self.norm(self.project(x)))


def _soft_bound_raw(init: float, lo: float, hi: float) -> float:
    """The raw value whose `lo + (hi - lo) * sigmoid(raw)` is `init`."""
    frac = (init - lo) / (hi - lo)
    return math.log(frac / (1.0 - frac))


class PolicyNetwork(nn.Module):
    """`pi_phi(C_1..N | I)` (a categorical per step) and `pi_theta(g, c_1..N | I, C_1..N)` (a diagonal,
    tanh-squashed Gaussian whose mean sees the image features and the one-hot types).

    The log-stds are learnable and state-independent: 3 for the grasp offset, one per (step, type)
    for the parameters, each soft-bounded (see `PolicyConfig`).
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        n, h = config.num_primitives, config.hidden_dim
        self.encoder = ImageEncoder(config)
        self.classifier = nn.Sequential(
            nn.Linear(config.feature_dim, h), nn.ReLU(), nn.Linear(h, n * NUM_TYPES)
        )
        self.conditional = nn.Sequential(
            nn.Linear(config.feature_dim + n * NUM_TYPES, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            # the Gaussian's mean over (g, c), then each parameter's sign logit (direction_heads)
            nn.Linear(h, config.action_dim + (n if config.direction_heads else 0)),
        )
        c = config
        self.grasp_log_std_raw = nn.Parameter(
            torch.full((3,), _soft_bound_raw(c.grasp_log_std_init, c.grasp_log_std_min, c.grasp_log_std_max))
        )
        self.param_log_std_raw = nn.Parameter(
            torch.full(
                (n, NUM_TYPES),
                _soft_bound_raw(c.param_log_std_init, c.param_log_std_min, c.param_log_std_max),
            )
        )

    def features(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)  # type: ignore[no-any-return]

    def type_logits(self, features: torch.Tensor) -> torch.Tensor:
        """(B, F) -> (B, N, K) logits of pi_phi."""
        return self.classifier(features).view(-1, self.config.num_primitives, NUM_TYPES)  # type: ignore[no-any-return]

    def grasp_log_std(self) -> torch.Tensor:
        c = self.config
        lo, hi = c.grasp_log_std_min, c.grasp_log_std_max
        return lo + (hi - lo) * torch.sigmoid(self.grasp_log_std_raw)  # log sigma in [lo, hi]

    def param_log_std(self) -> torch.Tensor:
        """(N, K): the log-std of step i's parameter when its type is k."""
        c = self.config
        lo, hi = c.param_log_std_min, c.param_log_std_max
        return lo + (hi - lo) * torch.sigmoid(self.param_log_std_raw)

    def action_distribution(
        self, features: torch.Tensor, types: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Given types (B, N): the mean and log-std of the pre-tanh Gaussian over (g, c_1..N), each
        (B, 3 + N), and the logit z of each parameter's sign (B, N), `P(s_i = +1) = sigmoid(z_i)`, or
        None without `direction_heads`."""
        one_hot = F.one_hot(types, NUM_TYPES).to(features.dtype).flatten(1)
        out = self.conditional(torch.cat([features, one_hot], dim=1))
        d = self.config.action_dim
        steps = torch.arange(self.config.num_primitives, device=types.device)
        param_log_std = self.param_log_std()[steps.unsqueeze(0), types]  # (B, N)
        grasp_log_std = self.grasp_log_std().expand(types.shape[0], 3)
        sign_logit = out[:, d:] if self.config.direction_heads else None
        return out[:, :d], torch.cat([grasp_log_std, param_log_std], dim=1), sign_logit


def load_pretrained_encoder(encoder: ImageEncoder, path: Path) -> None:
    """Load encoder weights from a local state_dict file (plain, or under the key "encoder")."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # damaged bytes raise whatever the unpickler trips on
        raise DataError(f"{path}: unreadable pretrained encoder weights: {err}") from err
    if isinstance(state, dict) and isinstance(state.get("encoder"), dict):
        state = state["encoder"]
    if not isinstance(state, dict):
        raise DataError(f"{path}: pretrained encoder weights must be a state_dict")
    try:
        encoder.load_state_dict(state)
    except RuntimeError as err:
        raise DataError(f"{path}: pretrained encoder weights do not fit this encoder: {err}") from err
    log.info("loaded pretrained encoder weights from %s", path)
