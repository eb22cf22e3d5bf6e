"""`Camera`: RGB-D frames with intrinsics and integer-nanosecond timestamps, read three ways.

- `read(timeout_s)`: block for the next frame;
- `async_read(timeout_s)`: the next frame newer than the last one this caller saw;
- `read_latest(max_age_s)`: the newest frame, raising `StaleDataError` when it is too old,
  so a policy never acts on a stale image.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agent.lifecycle import Lifecycle


@dataclass(frozen=True, kw_only=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels for an image of `width` x `height`; distortion as OpenCV orders it."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size {self.width} x {self.height}: expected positive")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r}: expected a positive focal length in px")

    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3 x 3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


class RGBDFrame(NamedTuple):
    """One aligned colour and depth frame.

    `rgb` is H x W x 3 uint8; `depth_m` is H x W float32 in metres, 0 where there is no depth.
    `seq` increases by one per frame the backend produced.
    """

    stamp_ns: int
    seq: int
    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    intrinsics: CameraIntrinsics


class Camera(Lifecycle):
    """An RGB-D camera."""

    @abstractmethod
    def read(self, timeout_s: float = 1.0) -> RGBDFrame:
        """Block until the next frame; `DeviceTimeoutError` after `timeout_s`."""

    @abstractmethod
    def async_read(self, timeout_s: float = 1.0) -> RGBDFrame:
        """The next frame newer than the last one returned to any reader; `DeviceTimeoutError` on timeout."""

    @abstractmethod
    def read_latest(self, max_age_s: float) -> RGBDFrame:
        """The newest frame at once; `StaleDataError` if it is older than `max_age_s`."""
