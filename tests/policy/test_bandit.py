"""On the synthetic bandit, BC plus 5 x 5 online trials raises success, and can flip a wrong sign."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.policy import PolicyTrainer, TrainerConfig
from tests.policy.bandit import (
    OPEN,
    ROTATE,
    HeldOutObject,
    adapt,
    noisy_demos,
    success_rate,
    tiny_policy_config,
)

pytestmark = [pytest.mark.unit, pytest.mark.slow]


def BANDIT_TRAINER(*, seed: int) -> TrainerConfig:  # noqa: N802 (reads as the config it names)
    """The online step these thresholds were measured with (the bandit's step in docs/experiments.md)."""
    return TrainerConfig(seed=seed, bc_random_shift_px=1, online_learning_rate=1e-2, grad_clip_norm=None)


# A held-out knob: bigger and darker than the training knobs.
KNOB = HeldOutObject("knob", patch_px=8, brightness=0.8, types=(ROTATE, OPEN), signs=(-1, -1))
# The same look, but its knob turns the other way from every demonstration.
REVERSED_KNOB = HeldOutObject("knob", patch_px=8, brightness=0.8, types=(ROTATE, OPEN), signs=(1, -1))


def _bc_then_adapt(tmp_path: Path, obj: HeldOutObject, seed: int, noise: float) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    demos = noisy_demos(rng, noise=noise)
    trainer = PolicyTrainer(tiny_policy_config(), BANDIT_TRAINER(seed=seed), tmp_path)
    trainer.train_bc(demos)
    bc = success_rate(trainer, obj, np.random.default_rng(1000 + seed), 300)
    adapt(trainer, obj, demos, rng, iterations=5, rollouts=5)
    assert trainer.version == 5
    return bc, success_rate(trainer, obj, np.random.default_rng(2000 + seed), 300)


def test_bc_from_noisy_demos_plus_25_trials_raises_success(tmp_path: Path) -> None:
    # Seeds 0 and 2 measured: BC 0.38 and 0.24, adapted 0.81 and 0.48 (mean gain 0.34; asserted 0.2).
    results = [_bc_then_adapt(tmp_path / str(seed), KNOB, seed, noise=0.15) for seed in (0, 2)]
    bc = np.mean([r[0] for r in results])
    adapted = np.mean([r[1] for r in results])
    assert adapted >= bc + 0.2, f"BC {bc:.2f} -> adapted {adapted:.2f}"


def test_25_trials_flip_a_parameter_sign_every_demo_gets_wrong(tmp_path: Path) -> None:
    # Seeds 0 and 1 measured: BC 0.15 and 0.13, adapted 0.77 and 0.64 (asserted 0.5).
    results = [_bc_then_adapt(tmp_path / str(seed), REVERSED_KNOB, seed, noise=0.03) for seed in (0, 1)]
    bc = np.mean([r[0] for r in results])
    adapted = np.mean([r[1] for r in results])
    assert bc < 0.25, f"BC {bc:.2f} should rarely open an object that turns the other way"
    assert adapted >= 0.5, f"BC {bc:.2f} -> adapted {adapted:.2f}"
