"""A synthetic contextual bandit shaped like the real problem: an image-like context shows an object's
category; success needs the right primitive sequence and parameters of the right sign."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.episodes import Episode
from agent.policy import OnlineTrial, PolicyConfig, PolicySample, PolicyTrainer
from agent.types import PrimitiveType

UNLOCK, ROTATE, OPEN = PrimitiveType.UNLOCK, PrimitiveType.ROTATE, PrimitiveType.OPEN
SIZE = 16

# category -> (patch colour, required types, required parameter signs)
CATEGORIES: dict[str, tuple[tuple[int, int, int], tuple[PrimitiveType, ...], tuple[int, ...]]] = {
    "lever": ((220, 40, 40), (UNLOCK, OPEN), (1, -1)),
    "knob": ((40, 200, 40), (ROTATE, OPEN), (-1, -1)),
    "drawer": ((40, 60, 220), (OPEN, OPEN), (1, 1)),
}


def tiny_policy_config() -> PolicyConfig:
    return PolicyConfig(
        image_size_px=SIZE,
        use_depth=False,
        encoder_channels=(8, 16),
        encoder_pool_cells=2,
        feature_dim=32,
        hidden_dim=32,
    )


@dataclass(frozen=True)
class HeldOutObject:
    """A held-out object: the category it looks like, how it looks, and what actually opens it."""

    category: str
    patch_px: int
    brightness: float
    types: tuple[PrimitiveType, ...]
    signs: tuple[int, ...]

    def image(self, rng: np.random.Generator) -> npt.NDArray[np.uint8]:
        return render(self.category, rng, patch_px=self.patch_px, brightness=self.brightness)

    def success(self, sample: PolicySample) -> bool:
        return sample.types == self.types and all(
            np.sign(p) == s for p, s in zip(sample.params, self.signs, strict=True)
        )


def reward_and_tripped_step(obj: HeldOutObject, sample: PolicySample) -> tuple[float, int | None]:
    """The harness's rewards on the bandit: +1 for the right types and signs; a step of the right type
    and the wrong sign trips (-1, and the 1-based step, as a joint-current trip is credited); 0 for a
    wrong type before any trip."""
    for i, (kind, param, want_kind, want_sign) in enumerate(
        zip(sample.types, sample.params, obj.types, obj.signs, strict=True)
    ):
        if kind != want_kind:
            return 0.0, None
        if np.sign(param) != want_sign:
            return -1.0, i + 1
    return 1.0, None


def render(
    category: str, rng: np.random.Generator, *, patch_px: int = 6, brightness: float = 1.0
) -> npt.NDArray[np.uint8]:
    colour = np.array(CATEGORIES[category][0], dtype=np.float64) * brightness
    image = rng.uniform(0, 60, size=(SIZE, SIZE, 3))
    y, x = rng.integers(0, SIZE - patch_px + 1, size=2)
    image[y : y + patch_px, x : x + patch_px] = colour
    return np.clip(image, 0, 255).astype(np.uint8)


def noisy_demos(rng: np.random.Generator, per_category: int = 10, noise: float = 0.15) -> list[Episode]:
    """Demos whose types and parameter signs are each wrong with probability `noise`."""
    demos = []
    for category, (_, types, signs) in CATEGORIES.items():
        for k in range(per_category):
            shown = tuple(PrimitiveType(int(rng.integers(3))) if rng.random() < noise else t for t in types)
            params = tuple(float((-s if rng.random() < noise else s) * rng.uniform(0.4, 0.95)) for s in signs)
            grasp = tuple(float(v) for v in np.clip(rng.normal(0.0, 0.2, 3), -1, 1))
            demos.append(
                Episode(
                    image_rgb=render(category, rng),
                    image_depth_m=None,
                    grasp_offset=grasp,  # type: ignore[arg-type]
                    types=shown,
                    params=params,
                    object_id=f"{category}-{k}",
                    source="synthetic",
                    stamp_ns=k,
                )
            )
    return demos


def online_trial(
    image: npt.NDArray[np.uint8], sample: PolicySample, reward: float, tripped_step: int | None = None
) -> OnlineTrial:
    """What the update learns from: a draw on `image` and its reward."""
    return OnlineTrial(
        image_rgb=image,
        image_depth_m=None,
        types=sample.types,
        grasp_offset=sample.grasp_offset,
        params=sample.params,
        reward=reward,
        tripped_step=tripped_step,
    )


def success_rate(trainer: PolicyTrainer, obj: HeldOutObject, rng: np.random.Generator, trials: int) -> float:
    return float(np.mean([obj.success(trainer.policy.sample(obj.image(rng))) for _ in range(trials)]))


def adapt(
    trainer: PolicyTrainer,
    obj: HeldOutObject,
    demos: list[Episode],
    rng: np.random.Generator,
    *,
    iterations: int = 5,
    rollouts: int = 5,
) -> list[float]:
    """The paper's protocol on the bandit: per iteration, `rollouts` sampled trials then one update."""
    per_iteration = []
    for _ in range(iterations):
        trials = []
        for _ in range(rollouts):
            image = obj.image(rng)
            sample = trainer.policy.sample(image)
            reward = 1.0 if obj.success(sample) else 0.0
            trials.append(online_trial(image, sample, reward))
        per_iteration.append(float(np.mean([t.reward for t in trials])))
        trainer.online_update(trials, demos)
    return per_iteration
