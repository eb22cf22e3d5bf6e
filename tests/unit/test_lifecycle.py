"""`Lifecycle` is an ABC: a device interface's `@abstractmethod`s are enforced on every backend."""

from __future__ import annotations

import pytest

from agent.arm.interface import Arm
from agent.base.interface import MobileBase
from agent.camera.interface import Camera
from agent.lifecycle import Lifecycle
from agent.odometry.interface import PoseSource
from agent.perception.segmentation import Segmenter
from agent.rewards.interface import RewardSource

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("interface", [MobileBase, Arm, Camera, PoseSource, RewardSource, Segmenter])
def test_a_backend_missing_an_abstract_method_cannot_be_instantiated(interface: type[Lifecycle]) -> None:
    incomplete = type(f"Incomplete{interface.__name__}", (interface,), {})
    with pytest.raises(TypeError, match="abstract"):
        incomplete()
