"""The Intel RealSense T265 as a `PoseSource`, through `pyrealsense2` (imported only when opened).

The T265 is discontinued: librealsense v2.53.1 is the last release that drives it, and PyPI has no
pyrealsense2 wheel of that version for the Jetson (aarch64). Build it there:

    git clone --branch v2.53.1 --depth 1 https://github.com/IntelRealSense/librealsense
    cd librealsense && mkdir build && cd build
    cmake .. -DBUILD_PYTHON_BINDINGS=ON -DPYTHON_EXECUTABLE=/work/main/.venv/bin/python \
             -DCMAKE_BUILD_TYPE=Release -DFORCE_RSUSB_BACKEND=ON -DBUILD_EXAMPLES=OFF
    make -j4 && sudo make install   # then put the built pyrealsense2 .so on the venv's path
    sudo cp ../config/99-realsense-libusb.rules /etc/udev/rules.d/ && sudo udevadm trigger

The T265 pose frame is right-handed with y up and -z forward at start (librealsense). The planar
base pose is projected from it and moved from the camera to the base origin by `camera_in_base`.
"""

from __future__ import annotations

import importlib
import logging
import math
import threading
from dataclasses import dataclass
from typing import Any

from agent.clock import Clock
from agent.errors import DeviceConnectionError, DeviceTimeoutError, StaleDataError
from agent.odometry.interface import PoseSource, VisualOdometrySample
from agent.ranges import bounded, check_ranges
from agent.types import BodyTwist, Pose2D, wrap_angle

log = logging.getLogger(__name__)

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]  # x, y, z, w


_ON_BASE = "on the Ranger Mini 2, a 74 x 50 cm base"


@dataclass(frozen=True, kw_only=True)
class T265Config:
    """Which T265 and where it sits on the base (a level, forward-looking mount)."""

    serial: str | None = None  # None: the first T265 found
    camera_x: float = bounded(0.0, -1.0, 1.0, "m", _ON_BASE)  # T265 origin in the base frame
    camera_y: float = bounded(0.0, -1.0, 1.0, "m", _ON_BASE)
    camera_yaw: float = bounded(0.0, -math.pi, math.pi, "rad", "a heading, wrapped to [-pi, pi]")

    @property
    def camera_in_base(self) -> Pose2D:
        return Pose2D(self.camera_x, self.camera_y, self.camera_yaw)

    def __post_init__(self) -> None:
        check_ranges(self)


def t265_to_planar(
    translation: Vector3,
    rotation: Quaternion,
    velocity: Vector3,
    angular_velocity: Vector3,
    camera_in_base: Pose2D,
) -> tuple[Pose2D, BodyTwist]:
    """Project a T265 pose and its velocities (T265 frame: x right, y up, z back) onto the base's plane.

    Returns the base pose in the T265's start frame (x forward, y left) and the base body twist.
    """
    qx, qy, qz, qw = rotation
    # camera heading: forward is -z; yaw = atan2(R[0,2], R[2,2]) rotates about +y (up)
    camera_yaw = math.atan2(2.0 * (qx * qz + qw * qy), 1.0 - 2.0 * (qx * qx + qy * qy))
    camera = Pose2D(-translation[2], -translation[0], camera_yaw)
    base = camera.compose(camera_in_base.inverse())  # base = camera ⊕ T_camera_base
    wz = angular_velocity[1]
    vcx, vcy = -velocity[2], -velocity[0]  # camera velocity in the planar frame
    # rigid body: v_base = v_camera + ω × (p_base - p_camera), then into the base body frame
    rx, ry = base.x - camera.x, base.y - camera.y
    vbx, vby = vcx - wz * ry, vcy + wz * rx
    c, s = math.cos(base.yaw), math.sin(base.yaw)
    return Pose2D(base.x, base.y, wrap_angle(base.yaw)), BodyTwist(c * vbx + s * vby, -s * vbx + c * vby, wz)


class T265PoseSource(PoseSource):
    """Pose samples from a T265, received on librealsense's callback thread, stamped with `clock`."""

    def __init__(self, config: T265Config, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self._lock = threading.Lock()
        self._latest: VisualOdometrySample | None = None
        self._pipeline: Any = None
        self.dropped = 0

    def _open(self) -> None:
        try:
            rs: Any = importlib.import_module("pyrealsense2")
        except ImportError as err:
            raise DeviceConnectionError(
                "pyrealsense2 is not installed: build librealsense v2.53.1 with Python bindings "
                "(the last release that drives the T265); see agent/odometry/t265.py"
            ) from err
        self._rs = rs
        rs_config = rs.config()
        if self.config.serial is not None:
            rs_config.enable_device(self.config.serial)
        rs_config.enable_stream(rs.stream.pose)
        pipeline = rs.pipeline()
        try:
            pipeline.start(rs_config, self._on_frame)
        except RuntimeError as err:
            raise DeviceConnectionError(f"cannot start the T265 pose stream: {err}") from err
        self._pipeline = pipeline
        log.info("T265 pose stream started")

    def _close(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError:
                log.warning("T265 pipeline did not stop cleanly", exc_info=True)

    def _on_frame(self, frame: Any) -> None:
        stamp_ns = self.clock.now_ns()
        try:
            data = frame.as_pose_frame().get_pose_data()
            t, r, v, w = data.translation, data.rotation, data.velocity, data.angular_velocity
            pose, twist = t265_to_planar(
                (t.x, t.y, t.z),
                (r.x, r.y, r.z, r.w),
                (v.x, v.y, v.z),
                (w.x, w.y, w.z),
                self.config.camera_in_base,
            )
            sample = VisualOdometrySample(stamp_ns, pose, twist, int(data.tracker_confidence))
        except (AttributeError, RuntimeError, ValueError):  # a malformed frame is counted and dropped
            self.dropped += 1
            log.debug("dropped a malformed T265 frame", exc_info=True)
            return
        with self._lock:
            self._latest = sample

    def latest(self, max_age_s: float | None = None) -> VisualOdometrySample:
        self._require_open()
        with self._lock:
            sample = self._latest
        if sample is None:
            raise DeviceTimeoutError("no T265 pose sample yet")
        if max_age_s is not None and (self.clock.now_ns() - sample.stamp_ns) * 1e-9 > max_age_s:
            raise StaleDataError(f"newest T265 pose is older than {max_age_s} s")
        return sample
