"""The paper's action-replay baseline: k nearest demonstrations by image embedding (system.md).

- Open loop (`KNNPolicy`): match I_s once against the demonstrations' start images and replay the
  nearest demonstration's whole action (grasp offset, primitive types and parameters).
- Closed loop (`ClosedLoopKNNExecutor`): the grasp offset from the I_s match, then before every
  constrained primitive a fresh camera frame is matched against the demonstrations' frames taken before
  that same step, and the matched demonstration's step is replayed; the trajectory ends when the
  demonstration whose step ran last has no further step.
Both run inside the ordinary trial (`agent.loop.trial.TrialSteps` through `evaluate_policy`): the same
primitives, safety monitor, reset and close as every other trial.

The embedding is pluggable (`KNNConfig.embedding`): `downsampled` (the default, offline) is the RGB image
area-averaged to `image_size` x `image_size`, each image standardised (zero mean, unit variance over
its pixels, so brightness and contrast do not decide the match) and L2-normalised; `clip` is CLIP's
image features from a local model folder (`clip_model_path`; nothing is downloaded).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from agent.episodes import Episode
from agent.errors import ConfigError, DataError
from agent.primitives.config import PrimitiveConfig
from agent.primitives.executor import PrimitiveExecutor
from agent.robot import Robot
from agent.trials.record import PhaseTiming, SampledAction, step_phase
from agent.types import NO_WIDENING, PrimitiveType, Widening

log = logging.getLogger(__name__)

Embedding = Literal["downsampled", "clip"]
Vectors = npt.NDArray[np.float32]
RGB = npt.NDArray[np.uint8]


@dataclass(frozen=True, kw_only=True)
class KNNConfig:
    """The baseline's settings: the image embedding and how many neighbours vote."""

    embedding: Embedding = "downsampled"
    image_size: int = 16  # downsampled: side of the averaged image (pixels)
    clip_model_path: Path | None = None  # clip: a local folder as written by `save_pretrained`
    device: str = "cpu"
    # Neighbours that vote on the primitive sequence (types); the nearest of the winning sequence is
    # replayed. 1: the nearest demonstration, as the paper's replay.
    k: int = 1

    def __post_init__(self) -> None:
        if not 2 <= self.image_size <= 128:
            raise ValueError(f"image_size = {self.image_size!r}: expected 2 .. 128 pixels")
        if self.k < 1:
            raise ValueError(f"k = {self.k!r}: expected at least 1 neighbour")
        if self.embedding == "clip" and self.clip_model_path is None:
            raise ValueError('embedding = "clip" needs clip_model_path (a local CLIP model folder)')


class ImageEmbedder(Protocol):
    """Images to unit vectors; nearer in cosine is more alike."""

    def embed(self, images: Sequence[RGB]) -> Vectors: ...


# ---- pure maths ---------------------------------------------------------------------------------------


def normalise_rows(x: npt.NDArray[np.floating[Any]]) -> Vectors:
    """Each row scaled to unit L2 norm (a zero row stays zero)."""
    x = np.asarray(x, dtype=np.float32)
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return np.asarray(x / np.where(norms > 0.0, norms, 1.0), dtype=np.float32)


def nearest(query: Vectors, keys: Vectors, k: int) -> npt.NDArray[np.int64]:
    """Indices of the `k` rows of `keys` most cosine-similar to the unit vector `query`, nearest first
    (ties to the lower index, so a match is reproducible)."""
    if keys.ndim != 2 or keys.shape[0] == 0:
        raise DataError("knn: no keys to match against")
    if query.shape != (keys.shape[1],):
        raise DataError(f"knn: query of shape {query.shape}, keys of width {keys.shape[1]}")
    similarity = keys @ query
    order = np.lexsort((np.arange(len(similarity)), -similarity))
    return np.asarray(order[: min(k, len(order))], dtype=np.int64)


def vote(neighbours: Sequence[int], labels: Sequence[object]) -> int:
    """The neighbour to replay: the nearest of those whose label (primitive sequence) is the most common
    among `neighbours` (nearest first); ties between labels go to the one with the nearer member."""
    counts = Counter(labels[i] for i in neighbours)
    best = max(counts.values())
    return next(i for i in neighbours if counts[labels[i]] == best)


# ---- embeddings ---------------------------------------------------------------------------------------


class DownsampledEmbedder:
    """The offline default: area-averaged RGB at `size` x `size`, standardised per image, unit norm."""

    def __init__(self, size: int = 16) -> None:
        self.size = size

    def embed(self, images: Sequence[RGB]) -> Vectors:
        rows = []
        for rgb in images:
            small = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_AREA).astype(np.float32)
            flat = small.reshape(-1)
            std = float(flat.std())
            rows.append((flat - flat.mean()) / (std if std > 1e-6 else 1.0))
        return normalise_rows(np.stack(rows))


class ClipImageEmbedder:
    """CLIP's image features (`get_image_features`) from a local folder, as the paper's embedding; the
    model and its image processor load with `local_files_only=True`."""

    def __init__(self, model_path: Path, device: str = "cpu") -> None:
        if not model_path.is_dir():
            raise ConfigError(f"knn: CLIP model folder {model_path} does not exist")
        try:
            import torch  # noqa: PLC0415  (heavy, optional: only when this embedding is chosen)
            from transformers import CLIPImageProcessor, CLIPModel  # noqa: PLC0415
        except ImportError as err:
            raise ConfigError(
                "knn: the CLIP embedding needs 'transformers' (pip install 'owmm[clip]')"
            ) from err
        try:
            self._processor: Any = CLIPImageProcessor.from_pretrained(str(model_path), local_files_only=True)
            model: Any = CLIPModel.from_pretrained(str(model_path), local_files_only=True)
        except (OSError, ValueError) as err:
            raise ConfigError(f"knn: cannot load a CLIP model from {model_path}: {err}") from err
        model.eval()
        self._model = model.to(device)
        self._device = device
        self._torch: Any = torch

    def embed(self, images: Sequence[RGB]) -> Vectors:
        inputs = self._processor(images=list(images), return_tensors="pt")
        with self._torch.inference_mode():
            out = self._model.get_image_features(pixel_values=inputs["pixel_values"].to(self._device))
        features = out if hasattr(out, "detach") else out.pooler_output  # a tensor, or an output object
        return normalise_rows(features.detach().cpu().numpy())


def make_embedder(config: KNNConfig) -> ImageEmbedder:
    if config.embedding == "clip":
        assert config.clip_model_path is not None  # checked by KNNConfig
        return ClipImageEmbedder(config.clip_model_path, config.device)
    return DownsampledEmbedder(config.image_size)


# ---- open loop ----------------------------------------------------------------------------------------


def replay(episode: Episode) -> SampledAction:
    """A demonstration's action as a trial records it: a deterministic replay (probability 1)."""
    return SampledAction(
        types=episode.types,
        grasp_offset=episode.grasp_offset,
        params=episode.params,
        log_prob_types=0.0,
        log_prob_params=0.0,
        policy_version=0,
    )


class KNNPolicy:
    """Open-loop action replay: I_s matched once to the demonstrations' start images. Satisfies what
    `agent.adapters.evaluate_policy` asks of a policy; it never learns (version 0 always)."""

    def __init__(self, demos: Sequence[Episode], embedder: ImageEmbedder, *, k: int = 1) -> None:
        if not demos:
            raise DataError("knn: no demonstrations to replay")
        self.demos = list(demos)
        self.embedder = embedder
        self.k = k
        self.keys = embedder.embed([d.image_rgb for d in self.demos])
        self.labels = [tuple(t.name for t in d.types) for d in self.demos]
        self.matches: list[int] = []  # the demonstration replayed, per call

    @property
    def version(self) -> int:
        return 0

    def match(self, image_rgb: RGB) -> int:
        neighbours = nearest(self.embedder.embed([image_rgb])[0], self.keys, self.k)
        return vote([int(i) for i in neighbours], self.labels)

    def act_greedy(self, image_rgb: RGB, image_depth_m: npt.NDArray[np.float32] | None) -> SampledAction:
        index = self.match(image_rgb)
        self.matches.append(index)
        log.info("knn: I_s matched demo %d (%s)", index, self.demos[index].object_id)
        return replay(self.demos[index])

    def sample(
        self,
        image_rgb: RGB,
        image_depth_m: npt.NDArray[np.float32] | None,
        rng: np.random.Generator,
        *,
        widen: Widening = NO_WIDENING,
    ) -> SampledAction:
        """The replay is deterministic: the same as `act_greedy` (`rng` and `widen` are not used: a
        replayed demonstration has no distribution to widen)."""
        return self.act_greedy(image_rgb, image_depth_m)


# ---- closed loop --------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class StepFrames:
    """One demonstration with the camera frame seen before each of its constrained primitives
    (`frames[i]` before step i), recorded by replaying it where it was demonstrated."""

    episode: Episode
    frames: tuple[RGB, ...]

    def __post_init__(self) -> None:
        if len(self.frames) != len(self.episode.types):
            raise DataError(
                f"knn: {len(self.frames)} step frames for a demonstration of {len(self.episode.types)} steps"
            )


@dataclass(frozen=True, kw_only=True)
class ExecutedStep:
    step: int
    kind: PrimitiveType
    param: float
    demo: int  # index into the step-frame demonstrations


class StepIndex:
    """Per step i, the embeddings of the frames taken before step i, and which demonstration each is."""

    def __init__(self, demos: Sequence[StepFrames], embedder: ImageEmbedder, *, k: int = 1) -> None:
        if not demos:
            raise DataError("knn: no step frames to match against")
        self.demos = list(demos)
        self.embedder = embedder
        self.k = k
        longest = max(len(d.frames) for d in self.demos)
        self.owners: list[list[int]] = [
            [j for j, d in enumerate(self.demos) if len(d.frames) > i] for i in range(longest)
        ]
        self.keys = [
            embedder.embed([self.demos[j].frames[i] for j in owners]) for i, owners in enumerate(self.owners)
        ]

    @property
    def steps(self) -> int:
        return len(self.owners)

    def match(self, step: int, image_rgb: RGB) -> int:
        """The demonstration whose frame before `step` is nearest `image_rgb` (k-vote on its step type)."""
        owners = self.owners[step]
        neighbours = nearest(self.embedder.embed([image_rgb])[0], self.keys[step], self.k)
        labels = [self.demos[j].episode.types[step].name for j in owners]
        return owners[vote([int(i) for i in neighbours], labels)]


class ClosedLoopKNNExecutor(PrimitiveExecutor):
    """The trial's executor for closed-loop replay: the grasp with the I_s match's offset (the action
    given), then before each step a fresh frame matched by `StepIndex` and that demonstration's step
    replayed. `history` is what the last execution replayed (the trial records only the I_s match)."""

    def __init__(
        self, config: PrimitiveConfig | None, index: StepIndex, *, frame_timeout_s: float = 2.0
    ) -> None:
        super().__init__(config)
        self.index = index
        self.frame_timeout_s = frame_timeout_s
        self.history: list[ExecutedStep] = []

    def run_steps(
        self,
        robot: Robot,
        action: SampledAction,
        timings: list[PhaseTiming],
        notes: list[str],
        *,
        track: Callable[[], None] | None = None,
    ) -> None:
        """After the grasp, each step from the demonstration nearest a fresh frame; `history` says which."""
        self.history = []
        for step in range(self.index.steps):
            frame = robot.camera.async_read(self.frame_timeout_s)
            demo = self.index.match(step, frame.rgb)
            episode = self.index.demos[demo].episode
            kind, c = episode.types[step], episode.params[step]
            self.history.append(ExecutedStep(step=step, kind=kind, param=c, demo=demo))
            notes.append(f"knn closed loop: step {step + 1} {kind.name} {c:+.2f} from demo {demo}")
            start = robot.clock.now_s()
            self.run_primitive(robot, kind, c, track=track)
            timings.append(PhaseTiming(step_phase(kind), robot.clock.now_s() - start))
            if len(episode.types) == step + 1:  # the demonstration replayed last ends here
                break
