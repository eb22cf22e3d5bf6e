"""`PoseSource`: a visual-odometry stream (the T265 on the robot) in its own fixed frame."""

from __future__ import annotations

from abc import abstractmethod
from typing import NamedTuple

from agent.lifecycle import Lifecycle
from agent.types import BodyTwist, Pose2D


class VisualOdometrySample(NamedTuple):
    """A planar pose (and body twist when the source gives one) with tracker confidence.

    `confidence` follows librealsense's T265 `tracker_confidence`: 0 failed, 1 low, 2 medium, 3 high.
    """

    stamp_ns: int
    pose: Pose2D
    twist: BodyTwist | None
    confidence: int


class PoseSource(Lifecycle):
    """A stream of visual-odometry samples."""

    @abstractmethod
    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        """The newest sample; `StaleDataError` if older than `max_age_s`, `DeviceTimeoutError` if none yet."""
