"""The `[perception]` config and its assembly: the segmenter chain and the calibrated intrinsics.

`build_segmenter` makes the segmenter chain from config (the model server first, the depth-plane
fallback when the server is down or finds nothing); `with_calibrated_intrinsics` puts the calibration
file's K on a frame. The adaptation loop runs the chain and the grasp geometry on its own start frame
(`agent.adapters.PerceptionGraspTargets`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

from agent.camera.interface import RGBDFrame
from agent.errors import DeviceError
from agent.perception.calibration_files import CameraCalibration
from agent.perception.depth_plane import DepthPlaneConfig, DepthPlaneSegmenter
from agent.perception.geometry import PerceptionError
from agent.perception.grasp import PerceptionConfig
from agent.perception.model_server import ModelServerConfig, ModelServerSegmenter
from agent.perception.segmentation import SegmentationMasks, Segmenter

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig:
    """`backend` is tried first; with `fallback`, the depth-plane segmenter follows it."""

    backend: Literal["model_server", "depth_plane"] = "model_server"
    fallback: bool = True
    model_server: ModelServerConfig = field(default_factory=ModelServerConfig)
    depth_plane: DepthPlaneConfig = field(default_factory=DepthPlaneConfig)


@dataclass(frozen=True, kw_only=True)
class GraspPerceptionConfig:
    """The `[perception]` table: segmentation, geometry and whose intrinsics a frame carries."""

    use_calibrated_intrinsics: bool = True  # the calibration file's K over the camera's own
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    geometry: PerceptionConfig = field(default_factory=PerceptionConfig)


def with_calibrated_intrinsics(frame: RGBDFrame, calibration: CameraCalibration) -> RGBDFrame:
    """`frame` carrying the calibration file's intrinsics instead of the camera's own (a calibrated K
    and distortion beat the factory values); `PerceptionError` when the file is for another image size."""
    K = calibration.intrinsics
    if (K.width, K.height) != (frame.intrinsics.width, frame.intrinsics.height):
        raise PerceptionError(
            f"calibration is for {K.width} x {K.height}, the camera streams "
            f"{frame.intrinsics.width} x {frame.intrinsics.height}"
        )
    return frame._replace(intrinsics=K)


class FallbackSegmenter(Segmenter):
    """Tries each segmenter in turn; a device error or an empty result moves on to the next.

    A segmenter that cannot open (a server that is down at start-up) is skipped, not fatal.
    """

    def __init__(self, segmenters: Sequence[Segmenter]) -> None:
        if not segmenters:
            raise ValueError("a fallback chain needs at least one segmenter")
        self._segmenters = list(segmenters)
        self._opened: list[Segmenter] = []

    def _open(self) -> None:
        for segmenter in self._segmenters:
            try:
                segmenter.open()
            except DeviceError as err:
                log.warning("%s unavailable, falling back: %s", type(segmenter).__name__, err)
                continue
            self._opened.append(segmenter)
        if not self._opened:
            raise DeviceError("no segmenter could be opened")

    def _close(self) -> None:
        while self._opened:
            self._opened.pop().close()

    def _segment(self, frame: RGBDFrame) -> SegmentationMasks:
        failures = []
        for segmenter in self._opened:
            try:
                return segmenter.segment(frame)
            except (DeviceError, PerceptionError) as err:
                log.warning("%s failed, trying the next: %s", type(segmenter).__name__, err)
                failures.append(f"{type(segmenter).__name__}: {err}")
        raise PerceptionError("every segmenter failed: " + "; ".join(failures))


def build_segmenter(
    config: SegmentationConfig, calibration: CameraCalibration, *, open_object: bool = False
) -> Segmenter:
    """The `[perception.segmentation]` chain. `open_object`: for the handle of an object that stands
    open (the close), whose leaf may be turned up to `max_open_door_yaw_rad` from facing the camera."""
    plane_config = config.depth_plane
    if open_object:
        plane_config = replace(plane_config, max_door_yaw_rad=plane_config.max_open_door_yaw_rad)
    depth_plane = DepthPlaneSegmenter(calibration.T_base_cam, plane_config)
    if config.backend == "depth_plane":
        return depth_plane
    server = ModelServerSegmenter(config.model_server)
    return FallbackSegmenter([server, depth_plane]) if config.fallback else server
