"""RealSense D435 backend: colour and depth aligned to colour through `pyrealsense2`.

`pyrealsense2` is an optional, robot-only dependency (librealsense 2.53.1 built on the Jetson); it is
imported when the camera opens, and its absence is a clear `DeviceConnectionError`. The SDK sits
behind the small `RealSenseDriver` protocol, so the stall-and-restart logic of `StreamingCamera` is
tested with a fake driver.
"""

from __future__ import annotations

import importlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agent.camera.interface import CameraIntrinsics
from agent.camera.streaming import CapturedFrame, StallHandler, StreamConfig, StreamingCamera
from agent.clock import Clock
from agent.errors import DeviceConnectionError, DeviceError, DeviceTimeoutError

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RealSenseConfig:
    """One D435. `serial` empty picks the first device found."""

    serial: str = ""
    width: int = 640
    height: int = 480
    fps: int = 30
    stream: StreamConfig = field(default_factory=StreamConfig)

    def __post_init__(self) -> None:
        if (self.width, self.height) not in {(640, 480), (848, 480), (1280, 720), (424, 240), (640, 360)}:
            raise ValueError(f"resolution {self.width} x {self.height}: not a D435 colour/depth mode")
        if self.fps not in (6, 15, 30, 60):
            raise ValueError(f"fps = {self.fps}: expected one of 6, 15, 30, 60")


class RealSenseDriver(Protocol):
    """The three SDK operations the camera needs."""

    def start(self) -> None:
        """Open the device and start the colour and depth streams; `DeviceError` on failure."""

    def stop(self) -> None:
        """Stop streaming; must not raise; unblocks a pending `wait`."""

    def wait(self, timeout_s: float) -> CapturedFrame:
        """The next colour frame and depth aligned to it; `DeviceTimeoutError` on timeout."""


class PyRealSenseDriver:
    """`RealSenseDriver` over `pyrealsense2`: a pipeline, `rs.align` to colour and the depth scale."""

    def __init__(self, config: RealSenseConfig) -> None:
        self._config = config
        self._rs: Any = None
        self._pipeline: Any = None
        self._align: Any = None
        self._depth_scale = 0.001
        self._intrinsics: CameraIntrinsics | None = None

    def start(self) -> None:
        try:
            rs = self._rs or importlib.import_module("pyrealsense2")
        except ImportError as err:
            raise DeviceConnectionError(
                "pyrealsense2 is not installed: build librealsense v2.53.1 with its Python bindings "
                "(README, 'RealSense on the Jetson')"
            ) from err
        self._rs = rs
        cfg = self._config
        try:
            rs_config = rs.config()
            if cfg.serial:
                rs_config.enable_device(cfg.serial)
            rs_config.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
            rs_config.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
            pipeline = rs.pipeline()
            profile = pipeline.start(rs_config)
            self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
            colour = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        except RuntimeError as err:  # the SDK raises RuntimeError for every device failure
            raise DeviceConnectionError(f"RealSense {cfg.serial or '(first)'} did not start: {err}") from err
        self._pipeline = pipeline
        self._align = rs.align(rs.stream.color)
        self._intrinsics = CameraIntrinsics(
            width=int(colour.width),
            height=int(colour.height),
            fx=float(colour.fx),
            fy=float(colour.fy),
            cx=float(colour.ppx),
            cy=float(colour.ppy),
            distortion=tuple(float(c) for c in colour.coeffs),
        )
        log.info(
            "RealSense started: %s at %d fps, depth scale %g m", self._intrinsics, cfg.fps, self._depth_scale
        )

    def stop(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError as err:
                log.debug("RealSense stop: %s", err)

    def wait(self, timeout_s: float) -> CapturedFrame:
        pipeline, intrinsics = self._pipeline, self._intrinsics
        if pipeline is None or intrinsics is None:
            raise DeviceError("RealSense pipeline is not running")
        try:
            frames = pipeline.wait_for_frames(max(1, round(timeout_s * 1000)))
        except RuntimeError as err:  # "Frame didn't arrive within N" is the SDK's timeout
            raise DeviceTimeoutError(f"RealSense: no frame within {timeout_s} s: {err}") from err
        try:  # the SDK raises RuntimeError here too, e.g. while the stall watchdog restarts the stream
            aligned = self._align.process(frames)
            colour, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not colour or not depth:
                raise DeviceError("RealSense frameset without colour or depth")
            rgb = np.asanyarray(colour.get_data()).copy()
            depth_raw = np.asanyarray(depth.get_data())
        except RuntimeError as err:
            raise DeviceError(f"RealSense: frameset unreadable: {err}") from err
        depth_m = (depth_raw.astype(np.float32) * self._depth_scale).astype(np.float32)
        return CapturedFrame(rgb=rgb, depth_m=depth_m, intrinsics=intrinsics)


DriverFactory = Callable[[RealSenseConfig], RealSenseDriver]


class RealSenseCamera(StreamingCamera):
    """A D435 as a `Camera`. Frames are stamped with the agent's clock on arrival, so their age in
    `read_latest` is measured on the same clock as everything else (the SDK's device clock is not)."""

    def __init__(
        self,
        config: RealSenseConfig,
        *,
        clock: Clock | None = None,
        on_stall: StallHandler | None = None,
        driver_factory: DriverFactory = PyRealSenseDriver,
    ) -> None:
        super().__init__(stream=config.stream, clock=clock, on_stall=on_stall)
        self.config = config
        self._driver = driver_factory(config)

    def _start_stream(self) -> None:
        self._driver.start()

    def _stop_stream(self) -> None:
        self._driver.stop()

    def _grab(self, timeout_s: float) -> CapturedFrame:
        frame = self._driver.wait(timeout_s)
        if not math.isfinite(float(frame.depth_m.max(initial=0.0))):
            raise DeviceError("RealSense depth contains non-finite values")
        return frame
