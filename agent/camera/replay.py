"""Replay of recorded RGB-D frames as a `Camera`: a folder of PNG frames, or a ROS 2 bag (rosbags).

A frame folder holds `intrinsics.toml` and, per frame, `<stamp_ns>_rgb.png` (8-bit colour) and
`<stamp_ns>_depth.png` (16-bit depth in mm, 0 = no depth, the RealSense's own encoding). A bag holds
`sensor_msgs/msg/Image` colour (rgb8 or bgr8) and depth (16UC1 in mm or 32FC1 in m) and a
`sensor_msgs/msg/CameraInfo`; colour and depth are paired by nearest header stamp.
"""

from __future__ import annotations

import logging
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.camera.intrinsics_io import intrinsics_from_table, intrinsics_to_toml
from agent.camera.streaming import CapturedFrame, StallHandler, StreamConfig, StreamingCamera
from agent.clock import Clock
from agent.errors import DataError, DeviceTimeoutError
from agent.storage import atomic_write_bytes

log = logging.getLogger(__name__)

_FRAME_NAME = re.compile(r"^(\d+)_rgb\.png$")


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """Where the recording is and how to play it. `rate` scales the recorded frame spacing (2 = twice
    as fast). Frames are restamped with the camera's clock on delivery unless `keep_stamps`."""

    path: Path
    kind: Literal["auto", "folder", "bag"] = "auto"
    loop: bool = False
    rate: float = 1.0
    keep_stamps: bool = False
    color_topic: str = "/camera/color/image_raw"
    depth_topic: str = "/camera/aligned_depth_to_color/image_raw"
    info_topic: str = "/camera/color/camera_info"
    max_pair_skew_s: float = 0.02  # colour and depth further apart than this are not a pair
    stream: StreamConfig = field(default_factory=StreamConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            raise ValueError(f"rate = {self.rate!r}: expected a positive factor")
        if not (math.isfinite(self.max_pair_skew_s) and self.max_pair_skew_s >= 0.0):
            raise ValueError(f"max_pair_skew_s = {self.max_pair_skew_s!r}: expected >= 0")


# --- frame folders ---------------------------------------------------------------------------------
def write_frame_folder(folder: Path, frames: Sequence[RGBDFrame]) -> None:
    """Record frames (one camera, one intrinsics) as a frame folder; depth is rounded to 1 mm."""
    if not frames:
        raise ValueError("no frames to write")
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(folder / "intrinsics.toml", intrinsics_to_toml(frames[0].intrinsics).encode())
    for frame in frames:
        if frame.intrinsics != frames[0].intrinsics:
            raise ValueError("every frame of a folder must share one intrinsics")
        ok_rgb, rgb_png = cv2.imencode(".png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        depth_mm = np.clip(np.round(frame.depth_m * 1000.0), 0, 65535).astype(np.uint16)
        ok_depth, depth_png = cv2.imencode(".png", depth_mm)
        if not (ok_rgb and ok_depth):
            raise DataError(f"could not encode frame {frame.stamp_ns} as PNG")
        atomic_write_bytes(folder / f"{frame.stamp_ns:019d}_rgb.png", rgb_png.tobytes())
        atomic_write_bytes(folder / f"{frame.stamp_ns:019d}_depth.png", depth_png.tobytes())


def load_frame_folder(folder: Path) -> list[CapturedFrame]:
    """Every frame of a folder in stamp order; `DataError` for a missing or unreadable file."""
    try:
        with (folder / "intrinsics.toml").open("rb") as f:
            table = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise DataError(f"{folder}/intrinsics.toml: {err}") from err
    intrinsics = intrinsics_from_table(table.get("intrinsics", {}))
    frames: list[CapturedFrame] = []
    for path in sorted(folder.iterdir()):
        match = _FRAME_NAME.match(path.name)
        if not match:
            continue
        depth_path = path.with_name(path.name.replace("_rgb.png", "_depth.png"))
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        depth_mm = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth_mm is None:
            raise DataError(f"{path} or its depth image is missing or unreadable")
        if depth_mm.dtype != np.uint16 or depth_mm.shape != bgr.shape[:2]:
            raise DataError(f"{depth_path}: expected 16-bit depth of size {bgr.shape[:2]}")
        frames.append(
            _checked(
                cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                depth_mm * np.float32(0.001),
                intrinsics,
                int(match.group(1)),
                str(path),
            )
        )
    if not frames:
        raise DataError(f"{folder} holds no frames")
    return frames


# --- ROS 2 bags ------------------------------------------------------------------------------------
def _image_array(msg: Any, where: str) -> npt.NDArray[Any]:
    encodings = {
        "rgb8": (np.uint8, 3),
        "bgr8": (np.uint8, 3),
        "16UC1": (np.uint16, 1),
        "mono16": (np.uint16, 1),
        "32FC1": (np.float32, 1),
    }
    if msg.encoding not in encodings:
        raise DataError(f"{where}: image encoding {msg.encoding!r} is not supported")
    dtype, channels = encodings[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    data = np.frombuffer(
        bytes(msg.data), dtype=np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    )
    if msg.step < msg.width * channels * itemsize or data.size * itemsize < msg.step * msg.height:
        raise DataError(f"{where}: {len(msg.data)} bytes do not hold {msg.height} rows of step {msg.step}")
    rows = data[: msg.step * msg.height // itemsize].reshape(msg.height, msg.step // itemsize)
    image = rows[:, : msg.width * channels].reshape(msg.height, msg.width, channels).astype(dtype)
    if msg.encoding == "bgr8":
        image = image[:, :, ::-1]
    return image if channels == 3 else image[:, :, 0]


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def load_bag_frames(
    path: Path, *, color_topic: str, depth_topic: str, info_topic: str, max_pair_skew_s: float = 0.02
) -> list[CapturedFrame]:
    """Colour frames paired with the nearest depth frame; intrinsics from the latest CameraInfo."""
    from rosbags.highlevel import AnyReader  # noqa: PLC0415 - only replay from bags needs rosbags
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    colours: list[tuple[int, npt.NDArray[Any]]] = []
    depths: list[tuple[int, npt.NDArray[Any]]] = []
    intrinsics: CameraIntrinsics | None = None
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            wanted = [c for c in reader.connections if c.topic in (color_topic, depth_topic, info_topic)]
            if {c.topic for c in wanted} != {color_topic, depth_topic, info_topic}:
                found = sorted({c.topic for c in reader.connections})
                raise DataError(
                    f"{path}: needs topics {color_topic}, {depth_topic}, {info_topic}; has {found}"
                )
            for connection, _, raw in reader.messages(connections=wanted):
                msg: Any = reader.deserialize(raw, connection.msgtype)
                where = f"{path}:{connection.topic}"
                if connection.topic == info_topic:
                    k = [float(v) for v in msg.k]
                    intrinsics = CameraIntrinsics(
                        width=int(msg.width),
                        height=int(msg.height),
                        fx=k[0],
                        fy=k[4],
                        cx=k[2],
                        cy=k[5],
                        distortion=tuple(float(v) for v in msg.d),
                    )
                elif connection.topic == color_topic:
                    colours.append((_stamp_ns(msg), _image_array(msg, where)))
                else:
                    image = _image_array(msg, where)
                    depth = image * np.float32(0.001) if image.dtype == np.uint16 else image
                    depths.append((_stamp_ns(msg), depth.astype(np.float32)))
    except DataError:
        raise
    except Exception as err:  # rosbags raises its own family for unreadable bags
        raise DataError(f"{path}: cannot read the bag: {err}") from err
    if intrinsics is None or not colours or not depths:
        raise DataError(f"{path}: no camera info, colour or depth messages")
    depth_stamps = np.array([s for s, _ in depths])
    frames = []
    for stamp, rgb in colours:
        nearest = int(np.argmin(np.abs(depth_stamps - stamp)))
        if abs(int(depth_stamps[nearest]) - stamp) > max_pair_skew_s * 1e9:
            log.debug("colour frame %d has no depth within %s s: dropped", stamp, max_pair_skew_s)
            continue
        frames.append(
            _checked(rgb.astype(np.uint8), depths[nearest][1], intrinsics, stamp, f"{path}@{stamp}")
        )
    if not frames:
        raise DataError(f"{path}: no colour frame has a depth frame within {max_pair_skew_s} s")
    return frames


def _checked(
    rgb: npt.NDArray[Any], depth_m: npt.NDArray[Any], intrinsics: CameraIntrinsics, stamp_ns: int, where: str
) -> CapturedFrame:
    size = (intrinsics.height, intrinsics.width)
    if rgb.shape != (*size, 3) or depth_m.shape != size:
        raise DataError(f"{where}: colour {rgb.shape} / depth {depth_m.shape} do not match intrinsics {size}")
    return CapturedFrame(
        rgb=rgb, depth_m=depth_m.astype(np.float32), intrinsics=intrinsics, stamp_ns=stamp_ns
    )


# --- the camera ------------------------------------------------------------------------------------
class ReplayCamera(StreamingCamera):
    """Plays a recording at its recorded pace (scaled by `rate`), once or in a loop. After the last
    frame of a one-shot replay the camera falls silent, as a stalled device would."""

    def __init__(
        self, config: ReplayConfig, *, clock: Clock | None = None, on_stall: StallHandler | None = None
    ) -> None:
        super().__init__(stream=config.stream, clock=clock, on_stall=on_stall)
        self.config = config
        self._frames: list[CapturedFrame] = []
        self._index = 0
        self._wait_s = 0.0
        self._wrap_gap_ns = 33_333_333  # the pause before a loop starts again

    @property
    def exhausted(self) -> bool:
        return not self.config.loop and self._index >= len(self._frames)

    def _start_stream(self) -> None:
        if not self._frames:
            self._frames = self._load()
            gaps = np.diff([f.stamp_ns or 0 for f in self._frames])
            self._wrap_gap_ns = int(np.median(gaps)) if gaps.size else 33_333_333
        self._index = 0
        self._wait_s = 0.0

    def _load(self) -> list[CapturedFrame]:
        cfg = self.config
        kind = cfg.kind
        if kind == "auto":
            kind = "folder" if (cfg.path / "intrinsics.toml").exists() else "bag"
        if kind == "folder":
            return load_frame_folder(cfg.path)
        return load_bag_frames(
            cfg.path,
            color_topic=cfg.color_topic,
            depth_topic=cfg.depth_topic,
            info_topic=cfg.info_topic,
            max_pair_skew_s=cfg.max_pair_skew_s,
        )

    def _stop_stream(self) -> None:
        pass  # frames stay loaded; a restart rewinds

    def _grab(self, timeout_s: float) -> CapturedFrame:
        if self.exhausted:
            self._stop.wait(timeout_s)
            raise DeviceTimeoutError("replay finished")
        if self._wait_s > timeout_s:
            self._stop.wait(timeout_s)
            self._wait_s -= timeout_s
            raise DeviceTimeoutError("next replayed frame is not due yet")
        self._stop.wait(self._wait_s)
        i = self._index % len(self._frames)
        frame = self._frames[i]
        self._index += 1
        following = self._frames[self._index % len(self._frames)]
        wraps = self._index % len(self._frames) == 0
        gap_ns = self._wrap_gap_ns if wraps else (following.stamp_ns or 0) - (frame.stamp_ns or 0)
        self._wait_s = max(0, gap_ns) * 1e-9 / self.config.rate
        return frame if self.config.keep_stamps else frame._replace(stamp_ns=None)
