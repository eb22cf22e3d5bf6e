"""The autonomous reward: CLIP similarity of I_f to an "open" and a "closed" text prompt.

+1 when I_f is nearer the open prompt, else 0 (a safety trip is -1 in the base class). The model and
its processor load from a local folder only (`local_files_only=True`): nothing is downloaded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.rewards.interface import RewardError, RewardOutcome, RewardRequest, RewardSource

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ClipConfig:
    """A local CLIP folder (as written by `save_pretrained`) and the two prompts."""

    model_path: Path | None = None
    open_prompt: str = "door that is open"
    closed_prompt: str = "door that is closed"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if not self.open_prompt.strip() or not self.closed_prompt.strip():
            raise ValueError("open_prompt and closed_prompt must not be empty")
        if self.open_prompt == self.closed_prompt:
            raise ValueError(f"open_prompt and closed_prompt are the same: {self.open_prompt!r}")


class ClipRewardSource(RewardSource):
    """Scores I_f against the prompts with a transformers `CLIPModel`; open() loads the model."""

    name = "clip"

    def __init__(self, config: ClipConfig) -> None:
        if config.model_path is None:
            raise RewardError("reward.clip.model_path is not set: name a local CLIP model folder")
        self.config = config
        self.model_path: Path = config.model_path
        self._model: Any = None
        self._processor: Any = None
        self._torch: Any = None

    def _open(self) -> None:
        if not self.model_path.is_dir():
            raise RewardError(f"CLIP model folder {self.model_path} does not exist")
        try:
            import torch  # noqa: PLC0415  (heavy, optional: only when this source is chosen)
            from transformers import CLIPModel, CLIPProcessor  # noqa: PLC0415
        except ImportError as err:
            raise RewardError("the CLIP reward needs 'transformers' (pip install 'owmm[clip]')") from err
        try:
            processor = CLIPProcessor.from_pretrained(str(self.model_path), local_files_only=True)
            model: Any = CLIPModel.from_pretrained(str(self.model_path), local_files_only=True)
        except (OSError, ValueError) as err:
            raise RewardError(f"cannot load a CLIP model from {self.model_path}: {err}") from err
        model.eval()
        self._model = model.to(self.config.device)
        self._processor = processor
        self._torch = torch
        log.info("CLIP reward model loaded from %s", self.model_path)

    def _close(self) -> None:
        self._model = self._processor = self._torch = None

    def similarities(self, rgb: Any) -> tuple[float, float]:
        """Cosine similarity of the image to (open prompt, closed prompt)."""
        self._require_open()
        inputs = self._processor(
            text=[self.config.open_prompt, self.config.closed_prompt],
            images=[rgb],
            return_tensors="pt",
            padding=True,
        )
        inputs = {k: v.to(self.config.device) for k, v in inputs.items()}
        with self._torch.inference_mode():
            out = self._model(**inputs)
        # image_embeds and text_embeds come back L2-normalised: the dot product is the cosine.
        sims = (out.image_embeds @ out.text_embeds.T)[0]
        return float(sims[0]), float(sims[1])

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        if request.question == "close_by_hand":
            return RewardOutcome(value=None, source=self.name, reason="CLIP cannot close an object")
        sim_open, sim_closed = self.similarities(request.final_rgb)
        if request.question == "closed":
            value = 1 if sim_closed > sim_open else 0
        else:
            value = 1 if sim_open > sim_closed else 0
        return RewardOutcome(
            value=value, source=self.name, reason=f"cos(open)={sim_open:.4f} cos(closed)={sim_closed:.4f}"
        )
