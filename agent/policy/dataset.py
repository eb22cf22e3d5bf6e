"""From demonstrations and trial records to tensors: image preprocessing and batches for the losses."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch.nn import functional as F  # noqa: N812 (the usual torch alias)

from agent.episodes import Episode, iter_episodes, load_episode
from agent.errors import DataError
from agent.policy.config import PolicyConfig
from agent.policy.objective_names import TripCredit
from agent.types import PrimitiveType


@dataclass(frozen=True, kw_only=True)
class OnlineTrial:
    """One executed rollout as the update needs it: I_s, the sampled actions, and the reward R."""

    image_rgb: npt.NDArray[np.uint8]
    image_depth_m: npt.NDArray[np.float32] | None
    types: tuple[PrimitiveType, ...]
    grasp_offset: tuple[float, float, float]
    params: tuple[float, ...]
    reward: float
    # The step a safety trip cut short (0 the grasp, i the i-th primitive); None: no trip, or a trip
    # after every step had finished.
    tripped_step: int | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.reward):
            raise DataError(f"online trial: reward {self.reward!r} is not finite")
        if self.tripped_step is not None and not 0 <= self.tripped_step <= len(self.types):
            raise DataError(
                f"online trial: tripped_step {self.tripped_step} is not a step "
                f"(0 the grasp, 1..{len(self.types)} a primitive)"
            )
        if len(self.params) != len(self.types) or len(self.grasp_offset) != 3:
            raise DataError(
                f"online trial: {len(self.types)} types, {len(self.params)} params and "
                f"{len(self.grasp_offset)} grasp components; expected N, N and 3"
            )


@dataclass(frozen=True)
class Batch:
    """Tensors for the losses: images (B, C, S, S), types (B, N) int64, actions (B, 3 + N) in [-1, 1]."""

    images: torch.Tensor
    types: torch.Tensor
    actions: torch.Tensor

    def __len__(self) -> int:
        return int(self.types.shape[0])


def preprocess_image(
    image_rgb: npt.NDArray[np.uint8], image_depth_m: npt.NDArray[np.float32] | None, config: PolicyConfig
) -> torch.Tensor:
    """H x W x 3 uint8 (and H x W depth in m, 0 = none) -> (C, S, S) float32 in [0, 1].

    Resizing happens first, on the integer image (see `_resize`), so a camera frame costs well under a
    millisecond; depth is resized the same way (holes blend into their edges; NaN cells read as 0).
    """
    if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise DataError(f"image_rgb must be H x W x 3 uint8, got {image_rgb.dtype} {image_rgb.shape}")
    size = config.image_size_px
    rgb = _resize(np.ascontiguousarray(image_rgb), size)
    channels = [torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0]
    if config.use_depth:
        if image_depth_m is None:
            depth = torch.zeros(1, size, size)  # RGB-only source: "no depth" everywhere
        else:
            if image_depth_m.shape != image_rgb.shape[:2]:
                raise DataError(f"depth {image_depth_m.shape} does not match rgb {image_rgb.shape[:2]}")
            depth_m = _resize(image_depth_m.astype(np.float32, copy=False), size)
            depth_m = np.where(np.isfinite(depth_m), depth_m, np.float32(0.0))  # NaN/inf: no depth
            depth = (torch.from_numpy(depth_m) / config.depth_max_m).clamp(0.0, 1.0).unsqueeze(0)  # d / d_max
        channels.append(depth)
    return torch.cat(channels, dim=0)


def _resize(image: npt.NDArray[Any], size: int) -> npt.NDArray[Any]:
    """Square resize; shrinking goes bilinear to twice the size, then 2 x 2 area averaging (close to a
    full area filter, and about ten times cheaper for a 640 x 480 frame)."""
    height, width = image.shape[:2]
    if (height, width) == (size, size):
        return image
    if min(height, width) > 2 * size:
        image = cv2.resize(image, (2 * size, 2 * size), interpolation=cv2.INTER_LINEAR)
    shrinking = min(image.shape[:2]) >= size
    resized: npt.NDArray[Any] = cv2.resize(
        image, (size, size), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    )
    return resized


def at_policy_resolution(episode: Episode, config: PolicyConfig) -> Episode:
    """`episode` with its images resized to the policy input, the first step of `preprocess_image`.

    The tensors `preprocess_image` makes from the result are those it makes from `episode`, bit for
    bit, and a demonstration kept for every online update holds S x S pixels instead of a camera frame
    (at 96 px, 1/33 of a 640 x 480 RGB-D frame).
    """
    size = config.image_size_px
    rgb, depth = episode.image_rgb, episode.image_depth_m
    return dataclasses.replace(
        episode,
        image_rgb=_resize(np.ascontiguousarray(rgb), size),
        image_depth_m=None if depth is None else _resize(depth.astype(np.float32, copy=False), size),
    )


def _check_length(types: Sequence[PrimitiveType], config: PolicyConfig, where: str) -> None:
    if len(types) != config.num_primitives:
        raise DataError(
            f"{where}: {len(types)} primitives, but the policy is configured for "
            f"num_primitives = {config.num_primitives}"
        )


def episode_name(episode: Episode) -> str:
    return f"episode of {episode.object_id!r} ({episode.source}, stamp_ns={episode.stamp_ns})"


class Example(Protocol):
    """What a batch is made of, demonstration or online trial alike: I_s and the action taken on it."""

    @property
    def image_rgb(self) -> npt.NDArray[np.uint8]: ...
    @property
    def image_depth_m(self) -> npt.NDArray[np.float32] | None: ...
    @property
    def types(self) -> tuple[PrimitiveType, ...]: ...
    @property
    def grasp_offset(self) -> tuple[float, float, float]: ...
    @property
    def params(self) -> tuple[float, ...]: ...


def examples_to_batch(examples: Sequence[Example], config: PolicyConfig, name: Callable[[int], str]) -> Batch:
    """The one conversion of examples into tensors; `name(i)` names example i in an error."""
    for i, example in enumerate(examples):
        _check_length(example.types, config, name(i))
    return Batch(
        images=torch.stack([preprocess_image(e.image_rgb, e.image_depth_m, config) for e in examples]),
        types=torch.tensor([[int(t) for t in e.types] for e in examples], dtype=torch.int64),
        actions=torch.tensor([[*e.grasp_offset, *e.params] for e in examples], dtype=torch.float32),
    )


def episodes_to_batch(episodes: Sequence[Episode], config: PolicyConfig) -> Batch:
    if not episodes:
        raise DataError("no demonstrations given")
    return examples_to_batch(episodes, config, lambda i: episode_name(episodes[i]))


def trials_to_batch(trials: Sequence[OnlineTrial], config: PolicyConfig) -> tuple[Batch, torch.Tensor]:
    """The online batch and its rewards (B,)."""
    if not trials:
        raise DataError("no online trials given")
    batch = examples_to_batch(trials, config, lambda i: f"online trial {i}")
    return batch, torch.tensor([t.reward for t in trials], dtype=torch.float32)


def trip_credit_masks(
    trials: Sequence[OnlineTrial], credit: TripCredit, num_primitives: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Which log-probability terms of each online sample its reward is credited to: a type mask (B, N)
    and an action mask (B, 3 + N) over (g_x, g_y, g_z, c_1..c_N), 1.0 = credited.

    "joint" (the paper) credits every term. "executed" credits a trial a safety trip cut short to the
    steps that ran: g when the trip came in the grasp (the grasp does not depend on the types), g and
    C_1..C_i, c_1..c_i when it came in primitive i. A primitive that never ran had no part in the
    reward, so its terms only add noise (REINFORCE's causality: unbiased). "tripped_step" credits it to
    the one continuous choice of the step that tripped, never to the types: g in the grasp, c_i in
    primitive i. That is a bias by design: a trip is a joint pushing against a constraint, which says
    the motion's direction or size was wrong more than its type or where it was grasped.
    """
    types = torch.ones((len(trials), num_primitives), dtype=torch.float32)
    actions = torch.ones((len(trials), 3 + num_primitives), dtype=torch.float32)
    if credit == "joint":
        return types, actions
    for j, trial in enumerate(trials):
        step = trial.tripped_step
        if step is None:
            continue
        types[j] = 0.0
        actions[j] = 0.0
        if credit == "executed":
            types[j, :step] = 1.0  # C_1..C_i (none for a trip in the grasp)
            actions[j, : 3 + step] = 1.0  # g, c_1..c_i
        elif step == 0:
            actions[j, :3] = 1.0  # the grasp G(g)
        else:
            actions[j, 2 + step] = 1.0  # c_i of primitive i (1-based), after the 3 grasp components
    return types, actions


def load_demonstrations(folder: Path, config: PolicyConfig) -> list[Episode]:
    """Every episode in `folder`, checked against the policy's N; a bad one is a DataError naming its file."""
    episodes = []
    for path in iter_episodes(folder):
        episode = load_episode(path)
        _check_length(episode.types, config, str(path))
        episodes.append(episode)
    if not episodes:
        raise DataError(f"{folder}: no episode files (*.episode.npz)")
    return episodes


def random_shift(images: torch.Tensor, max_shift_px: int, generator: torch.Generator) -> torch.Tensor:
    """Translate each image by up to +-max_shift_px (edge pixels repeat): BC augmentation."""
    if max_shift_px == 0:
        return images
    p = max_shift_px
    padded = F.pad(images, (p, p, p, p), mode="replicate")
    size = images.shape[-1]
    offsets = torch.randint(0, 2 * p + 1, (images.shape[0], 2), generator=generator).tolist()
    return torch.stack([padded[i, :, y : y + size, x : x + size] for i, (y, x) in enumerate(offsets)])
