"""Demonstration loading rejects a bad record, naming it; images are preprocessed to the policy's input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.episodes import Episode, save_episode
from agent.errors import DataError
from agent.policy import OnlineTrial, load_demonstrations
from agent.policy.config import PolicyConfig
from agent.policy.dataset import at_policy_resolution, preprocess_image, trip_credit_masks
from agent.types import PrimitiveType
from tests.policy.bandit import noisy_demos, tiny_policy_config

pytestmark = pytest.mark.unit


def _one_demo(types: tuple[PrimitiveType, ...] = (PrimitiveType.UNLOCK, PrimitiveType.OPEN)) -> Episode:
    demo = noisy_demos(np.random.default_rng(0), 1)[0]
    return dataclasses.replace(demo, types=types, params=(0.5,) * len(types))


def test_loads_a_folder_of_demonstrations(tmp_path: Path) -> None:
    for i, demo in enumerate(noisy_demos(np.random.default_rng(0), 2)):
        save_episode(tmp_path / f"d{i}", demo)
    assert len(load_demonstrations(tmp_path, tiny_policy_config())) == 6


def test_a_truncated_episode_file_is_rejected_by_name(tmp_path: Path) -> None:
    path = save_episode(tmp_path / "good", _one_demo())
    bad = tmp_path / "bad.episode.npz"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(DataError, match=r"bad\.episode\.npz: unreadable episode file"):
        load_demonstrations(tmp_path, tiny_policy_config())


def test_an_episode_with_the_wrong_number_of_primitives_is_rejected_by_name(tmp_path: Path) -> None:
    save_episode(tmp_path / "three", _one_demo((PrimitiveType.UNLOCK,) * 3))
    with pytest.raises(DataError, match=r"three\.episode\.npz: 3 primitives, .* num_primitives = 2"):
        load_demonstrations(tmp_path, tiny_policy_config())


def test_an_empty_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no episode files"):
        load_demonstrations(tmp_path, tiny_policy_config())


def test_preprocessing_resizes_and_scales_depth() -> None:
    config = dataclasses.replace(tiny_policy_config(), use_depth=True, depth_max_m=2.0)
    image = preprocess_image(np.full((40, 60, 3), 255, np.uint8), np.full((40, 60), 1.0, np.float32), config)
    assert image.shape == (4, 16, 16)
    assert float(image[:3].min()) == pytest.approx(1.0)
    assert float(image[3].mean()) == pytest.approx(0.5)


def test_missing_depth_reads_as_no_depth() -> None:
    config = dataclasses.replace(tiny_policy_config(), use_depth=True)
    image = preprocess_image(np.zeros((16, 16, 3), np.uint8), None, config)
    assert float(image[3].abs().max()) == 0.0


def _camera_demo(depth: bool = True) -> Episode:
    rng = np.random.default_rng(1)
    depth_m = rng.uniform(0.3, 5.0, (480, 640)).astype(np.float32)
    depth_m[100:140, 200:260] = np.nan  # holes and out-of-range cells as a D435 gives them
    return dataclasses.replace(
        _one_demo(),
        image_rgb=rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
        image_depth_m=depth_m if depth else None,
    )


@pytest.mark.parametrize("depth", [True, False])
def test_a_demo_at_policy_resolution_gives_the_same_input_tensor(depth: bool) -> None:
    config = PolicyConfig()
    demo = _camera_demo(depth)
    small = at_policy_resolution(demo, config)
    assert small.image_rgb.shape == (config.image_size_px, config.image_size_px, 3)
    assert torch.equal(
        preprocess_image(small.image_rgb, small.image_depth_m, config),
        preprocess_image(demo.image_rgb, demo.image_depth_m, config),
    )


def test_online_trial_rejects_a_non_finite_reward() -> None:
    with pytest.raises(DataError, match="reward"):
        OnlineTrial(
            image_rgb=np.zeros((4, 4, 3), np.uint8),
            image_depth_m=None,
            types=(PrimitiveType.OPEN,),
            grasp_offset=(0.0, 0.0, 0.0),
            params=(0.1,),
            reward=float("nan"),
        )


def _online(tripped_step: int | None, reward: float = -1.0) -> OnlineTrial:
    return OnlineTrial(
        image_rgb=np.zeros((8, 8, 3), np.uint8),
        image_depth_m=None,
        types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
        grasp_offset=(0.0, 0.0, 0.0),
        params=(0.5, -0.5),
        reward=reward,
        tripped_step=tripped_step,
    )


def test_joint_credit_credits_every_term_of_every_sample() -> None:
    types, actions = trip_credit_masks([_online(0), _online(2), _online(None, 1.0)], "joint", 2)
    assert types.tolist() == [[1.0, 1.0]] * 3
    assert actions.tolist() == [[1.0] * 5] * 3


def test_tripped_step_credit_blames_only_the_continuous_choice_of_the_step_that_tripped() -> None:
    types, actions = trip_credit_masks(
        [_online(0), _online(1), _online(2), _online(None, 1.0)], "tripped_step", 2
    )
    assert types.tolist() == [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]]
    assert actions.tolist() == [
        [1.0, 1.0, 1.0, 0.0, 0.0],  # the grasp: g
        [0.0, 0.0, 0.0, 1.0, 0.0],  # primitive 1: c_1
        [0.0, 0.0, 0.0, 0.0, 1.0],  # primitive 2: c_2
        [1.0] * 5,  # no trip
    ]


def test_executed_credit_drops_the_primitives_that_never_ran() -> None:
    types, actions = trip_credit_masks([_online(0), _online(1), _online(2)], "executed", 2)
    assert types.tolist() == [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
    assert actions.tolist() == [[1.0, 1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 0.0], [1.0] * 5]


@pytest.mark.parametrize("step", [-1, 3])
def test_an_online_trial_refuses_a_tripped_step_outside_its_steps(step: int) -> None:
    with pytest.raises(DataError, match="tripped_step"):
        _online(step)
