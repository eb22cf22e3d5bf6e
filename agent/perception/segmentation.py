"""`Segmenter`: door and handle masks for one RGB-D frame, whatever produced them.

Backends: the model-server client (`agent.perception.model_server`), the simulator's ground-truth
masks (`GroundTruthSegmenter`, here), and the model-free depth-plane fallback
(`agent.perception.depth_plane`). Each returns `SegmentationMasks` or raises; never None.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable, Collection
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.camera.interface import RGBDFrame
from agent.lifecycle import Lifecycle
from agent.perception.geometry import Mask, PerceptionError


class SegmentationMasks(NamedTuple):
    """Boolean H x W masks of the door (or drawer front) and its handle, and who made them."""

    door: Mask
    handle: Mask
    source: str
    stamp_ns: int = 0


def check_masks(masks: SegmentationMasks, frame: RGBDFrame) -> SegmentationMasks:
    """`PerceptionError` unless both masks match the frame's size and are non-empty."""
    shape = frame.depth_m.shape
    for name, mask in (("door", masks.door), ("handle", masks.handle)):
        if mask.shape != shape or mask.dtype != np.bool_:
            raise PerceptionError(f"{name} mask {mask.shape} {mask.dtype}: expected bool {shape}")
        if not mask.any():
            raise PerceptionError(f"the {name} mask from {masks.source} is empty")
    return masks


class Segmenter(Lifecycle):
    """Segments the door and the handle; backends implement `_segment`."""

    def segment(self, frame: RGBDFrame) -> SegmentationMasks:
        """Masks for `frame`; `PerceptionError` if nothing was found, device errors if a server failed."""
        self._require_open()
        return check_masks(self._segment(frame), frame)

    @abstractmethod
    def _segment(self, frame: RGBDFrame) -> SegmentationMasks: ...


LabelSource = Callable[[RGBDFrame], npt.NDArray[np.integer]]


class GroundTruthSegmenter(Segmenter):
    """Masks from a simulator's segmentation buffer (one label per pixel, e.g. pybullet body ids).

    `labels_for(frame)` returns the label image rendered with that frame; the label sets say which
    labels are the door and which the handle. Only for simulation and tests: the labels are privileged.
    """

    def __init__(
        self, labels_for: LabelSource, *, door_labels: Collection[int], handle_labels: Collection[int]
    ) -> None:
        if not door_labels or not handle_labels:
            raise ValueError("ground-truth segmentation needs at least one door and one handle label")
        self._labels_for = labels_for
        self._door_labels = np.array(sorted(door_labels))
        self._handle_labels = np.array(sorted(handle_labels))

    def _segment(self, frame: RGBDFrame) -> SegmentationMasks:
        labels = np.asarray(self._labels_for(frame))
        return SegmentationMasks(
            door=np.isin(labels, self._door_labels),
            handle=np.isin(labels, self._handle_labels),
            source="ground_truth",
            stamp_ns=frame.stamp_ns,
        )
