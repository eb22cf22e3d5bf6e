"""Shared helpers of the simulation tests."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from agent.primitives import PrimitiveConfig
from agent.robot import Robot
from harness.backend import open_sim_robot
from harness.catalogue import get_object
from harness.expert import TrialOutcome, expert_action, run_trial


def expert_trial(object_id: str, seed: int) -> TrialOutcome:
    """One expert trial on a fresh world."""
    with open_sim_robot(object_id=object_id, seed=seed) as robot:
        action = expert_action(get_object(object_id), PrimitiveConfig(), np.random.default_rng(seed))
        return run_trial(robot, action)


@pytest.fixture
def sim_robot() -> Iterator[Robot]:
    with open_sim_robot(object_id="train-C1", seed=0) as robot:
        yield robot
