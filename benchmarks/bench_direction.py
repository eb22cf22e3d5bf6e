"""The other direction on the synthetic bandit: the paper's tanh parameters against direction heads
(`PolicyConfig.direction_heads`, BC's `bc_direction_smoothing`), when no demo shows the wanted sign.

A step of the right type and the wrong sign trips (reward -1, credited to that step, as the harness's
joint-current trips are); the right types and signs give +1; wrong types 0. BC on noise-free bandit
demos, 5 x 5 trials, then the greedy success over 50 images. Seeds `OWMM_DIRECTION_SEEDS` (default 0-5).

Run: `.venv/bin/python -m benchmarks direction`.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np

from agent.policy import PolicyTrainer, TrainerConfig
from tests.policy.bandit import (
    OPEN,
    ROTATE,
    HeldOutObject,
    noisy_demos,
    online_trial,
    reward_and_tripped_step,
    tiny_policy_config,
)

OBJECTS = {
    "knob that pushes": HeldOutObject(
        "knob", patch_px=8, brightness=0.8, types=(ROTATE, OPEN), signs=(-1, 1)
    ),
    "knob that turns the other way and pushes": HeldOutObject(
        "knob", patch_px=8, brightness=0.8, types=(ROTATE, OPEN), signs=(1, 1)
    ),
}
OPTIONS = {"tanh (paper)": (False, 0.0), "heads, 0.1": (True, 0.1), "heads, 0.2": (True, 0.2)}


def adapted_success(obj: HeldOutObject, heads: bool, smoothing: float, seed: int) -> float:
    rng = np.random.default_rng(seed)
    demos = noisy_demos(rng, noise=0.0)
    config = dataclasses.replace(tiny_policy_config(), direction_heads=heads)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = PolicyTrainer(
            config,
            TrainerConfig(seed=seed, bc_random_shift_px=1, bc_direction_smoothing=smoothing),
            Path(tmp),
        )
        trainer.train_bc(demos)
        for _ in range(5):
            trials = []
            for _ in range(5):
                image = obj.image(rng)
                s = trainer.policy.sample(image)
                reward, step = reward_and_tripped_step(obj, s)
                trials.append(online_trial(image, s, reward, step))
            trainer.online_update(trials, demos)
        test = np.random.default_rng(2000 + seed)
        greedy = [obj.success(trainer.policy.act_deterministic(obj.image(test))) for _ in range(50)]
        return float(np.mean(greedy))


def main() -> None:
    seeds = [int(s) for s in os.environ.get("OWMM_DIRECTION_SEEDS", "0,1,2,3,4,5").split(",")]
    print(f"seeds {seeds}; greedy success after 5 x 5 trials (mean over seeds, then per seed)")
    for name, obj in OBJECTS.items():
        for option, (heads, smoothing) in OPTIONS.items():
            per_seed = [adapted_success(obj, heads, smoothing, seed) for seed in seeds]
            detail = " ".join(f"{v:.2f}" for v in per_seed)
            print(f"  {name}, {option}: {np.mean(per_seed):.2f}  ({detail})", flush=True)


if __name__ == "__main__":
    main()
