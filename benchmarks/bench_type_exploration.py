"""A type BC is sure against, on the synthetic bandit: the loop's widened search over the primitive types
(`LoopConfig.type_exploration_floor`), with BC's label smoothing (`bc_label_smoothing`) or with the
other direction too (`LoopConfig.sign_flip_probability`).

The held-out objects look like one category and open only with another's types: a lever-looking
door that turns like a knob (ROTATE, OPEN), a knob-looking door with a lever (UNLOCK, OPEN). As the
loop runs it: 5 x 5 trials, the successes batch (`update_batch = "successes"`), the floor on every trial
of an iteration that follows one without a success; a wrong sign on a right type trips (-1, credited to
that step), wrong types earn 0. Then the greedy success over 50 images. BC on noise-free demos, so no
demo ever shows the wanted types for that look. Seeds `OWMM_TYPE_SEEDS` (default 0-5).

Run: `.venv/bin/python -m benchmarks type_exploration`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from agent.policy import OnlineTrial, PolicyTrainer, TrainerConfig
from agent.types import NO_WIDENING, Widening
from tests.policy.bandit import (
    OPEN,
    ROTATE,
    UNLOCK,
    HeldOutObject,
    noisy_demos,
    online_trial,
    reward_and_tripped_step,
    tiny_policy_config,
)

OBJECTS = {
    "lever look, knob types": HeldOutObject(
        "lever", patch_px=8, brightness=0.8, types=(ROTATE, OPEN), signs=(-1, -1)
    ),
    "knob look, lever types": HeldOutObject(
        "knob", patch_px=8, brightness=0.8, types=(UNLOCK, OPEN), signs=(1, -1)
    ),
}
# option -> (the widening after an iteration without a success, bc_label_smoothing)
OPTIONS = {
    "paper": (NO_WIDENING, 0.0),
    "floor 0.5": (Widening(type_floor=0.5), 0.0),
    "smoothing 0.1": (NO_WIDENING, 0.1),
    "floor 0.5 + smoothing 0.1": (Widening(type_floor=0.5), 0.1),
    "floor 0.5 + smoothing 0.3": (Widening(type_floor=0.5), 0.3),
    "floor 0.5 + sign flip 0.3": (Widening(type_floor=0.5, sign_flip=0.3), 0.0),
}
# option -> (widening, smoothing, `online_success_imitation`, `online_gradient_steps`): the successes
# cloned in each update, over the default 10 steps and over option (viii)'s 40 (docs/experiments.md).
IMITATION = {
    "floor 0.5 + sign flip 0.3 + 40 steps": (Widening(type_floor=0.5, sign_flip=0.3), 0.0, 0.0, 40),
    "floor 0.5 + sign flip 0.3 + imitation 1": (Widening(type_floor=0.5, sign_flip=0.3), 0.0, 1.0, 10),
    "floor 0.5 + sign flip 0.3 + imitation 1 + 40 steps (viii)": (
        Widening(type_floor=0.5, sign_flip=0.3),
        0.0,
        1.0,
        40,
    ),
}


def adapted_success(
    obj: HeldOutObject,
    widening: Widening,
    smoothing: float,
    seed: int,
    *,
    imitation: float = 0.0,
    steps: int = TrainerConfig().online_gradient_steps,
) -> tuple[float, int]:
    """(greedy success after 5 x 5, successes among the 25 trials)."""
    rng = np.random.default_rng(seed)
    demos = noisy_demos(rng, noise=0.0)
    config = TrainerConfig(
        seed=seed,
        bc_random_shift_px=1,
        bc_label_smoothing=smoothing,
        online_success_imitation=imitation,
        online_gradient_steps=steps,
    )
    with tempfile.TemporaryDirectory() as tmp:
        trainer = PolicyTrainer(tiny_policy_config(), config, Path(tmp))
        trainer.train_bc(demos)
        earlier_successes: list[OnlineTrial] = []
        widen = False
        for _ in range(5):
            trials = []
            for _ in range(5):
                image = obj.image(rng)
                s = trainer.policy.sample(image, widen=widening if widen else NO_WIDENING)
                reward, step = reward_and_tripped_step(obj, s)
                trials.append(online_trial(image, s, reward, step))
            trainer.online_update(earlier_successes + trials, demos)
            earlier_successes += [t for t in trials if t.reward > 0]
            widen = not any(t.reward > 0 for t in trials)
        test = np.random.default_rng(2000 + seed)
        greedy = [obj.success(trainer.policy.act_deterministic(obj.image(test))) for _ in range(50)]
        return float(np.mean(greedy)), len(earlier_successes)


def main() -> None:
    seeds = [int(s) for s in os.environ.get("OWMM_TYPE_SEEDS", "0,1,2,3,4,5").split(",")]
    print(f"seeds {seeds}; greedy success after 5 x 5 trials (mean over seeds; per seed: greedy/successes)")
    only = os.environ.get("OWMM_TYPE_OPTIONS", "")  # comma-separated option names; empty: every one
    steps = TrainerConfig().online_gradient_steps
    options = {name: (w, s, 0.0, steps) for name, (w, s) in OPTIONS.items()} | IMITATION
    for name, obj in OBJECTS.items():
        for option, (widening, smoothing, imitation, n) in options.items():
            if only and option not in only.split(","):
                continue
            per_seed = [
                adapted_success(obj, widening, smoothing, seed, imitation=imitation, steps=n)
                for seed in seeds
            ]
            detail = " ".join(f"{g:.2f}/{n}" for g, n in per_seed)
            print(f"  {name}, {option}: {np.mean([g for g, _ in per_seed]):.2f}  ({detail})", flush=True)


if __name__ == "__main__":
    main()
