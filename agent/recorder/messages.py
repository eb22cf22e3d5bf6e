"""The bag's message types: standard ROS 2 ones where they exist, three of our own registered by text,
and the conversions from the agent's values (SI units, integer-nanosecond stamps) to them."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from functools import cache
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

# Events are few per trial and their payloads are the agent's own dataclasses, which grow fields: one
# kind string to filter on and a JSON body keep the bag's schema fixed while they do (and viewers show
# both as text). CAN frames and arm commands get typed fields: they are streams to plot and replay.
CUSTOM_MSGS = {
    "owmm_msgs/msg/CanFrame": """
# One raw frame on the base's CAN bus. header.stamp, on the agent's clock: received, the kernel's
# receive stamp (SO_TIMESTAMP); sent, when the send returned. header.frame_id: "can" (on the bus), or
# "can_bcm" (the content handed to the kernel's cyclic stream, which sends it every period from then).
std_msgs/Header header
uint32 id
bool is_extended
bool is_tx  # sent by the agent (or the kernel's BCM on its behalf); false: received from a device
uint8[] data
""",
    "owmm_msgs/msg/ArmCommand": """
# A command given to the arm backend, after limits. header.frame_id: the twist's frame (base or tool).
std_msgs/Header header
string kind  # ee_twist, gripper or stop
geometry_msgs/Twist twist  # m/s and rad/s
float64 duration_s  # the command stops by itself after this
float64 gripper_opening  # 0 closed .. 1 open; NaN unless kind is gripper
""",
    "owmm_msgs/msg/Event": """
# Something the agent decided or noticed; docs/recorder.md lists the kinds and their JSON bodies.
std_msgs/Header header
string kind
string json
""",
}

JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")  # the xArm 6's own names


@cache
def typestore() -> Typestore:
    """ROS 2 Humble's types plus ours (built once: parsing the definitions takes a while)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in CUSTOM_MSGS.items():
        store.register(get_types_from_msg(text, name))
    return store


def _cls(msgtype: str) -> Any:
    return typestore().types[msgtype]


def stamp(stamp_ns: int) -> Any:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return _cls("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    return _cls("std_msgs/msg/Header")(stamp=stamp(stamp_ns), frame_id=frame_id)


def stamp_ns_of(header_msg: Any) -> int:
    return int(header_msg.stamp.sec) * 1_000_000_000 + int(header_msg.stamp.nanosec)


def image(stamp_ns: int, frame_id: str, array: npt.NDArray[Any], encoding: str) -> Any:
    """rgb8 for H x W x 3 uint8, 32FC1 for H x W float32 (metres, as the agent holds depth: exact)."""
    a = np.ascontiguousarray(array)
    height, width = a.shape[:2]
    return _cls("sensor_msgs/msg/Image")(
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=a.strides[0],
        data=a.reshape(-1).view(np.uint8),
    )


def image_array(msg: Any) -> npt.NDArray[Any]:
    """The array of an rgb8 or 32FC1 image (the inverse of `image`)."""
    raw = np.asarray(msg.data, dtype=np.uint8)
    if msg.encoding == "rgb8":
        return raw.reshape(msg.height, msg.width, 3)
    if msg.encoding == "32FC1":
        return raw.view(np.float32).reshape(msg.height, msg.width)
    raise ValueError(f"image encoding {msg.encoding!r}: expected rgb8 or 32FC1")


def camera_info(
    stamp_ns: int,
    frame_id: str,
    *,
    width: int,
    height: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    distortion: tuple[float, ...],
) -> Any:
    k = np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0])
    p = np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
    roi = _cls("sensor_msgs/msg/RegionOfInterest")(
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return _cls("sensor_msgs/msg/CameraInfo")(
        header=header(stamp_ns, frame_id),
        height=height,
        width=width,
        distortion_model="plumb_bob" if len(distortion) in (0, 5) else "rational_polynomial",
        d=np.array(distortion, dtype=np.float64),
        k=k,
        r=np.eye(3).reshape(-1),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def _vector3(x: float, y: float, z: float) -> Any:
    return _cls("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def twist(linear: tuple[float, float, float], angular: tuple[float, float, float]) -> Any:
    return _cls("geometry_msgs/msg/Twist")(linear=_vector3(*linear), angular=_vector3(*angular))


def quaternion_from_yaw(yaw: float) -> Any:
    return _cls("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def odometry(
    stamp_ns: int,
    frame_id: str,
    child_frame_id: str,
    *,
    x: float,
    y: float,
    yaw: float,
    vx: float,
    vy: float,
    wz: float,
    pose_covariance_xy_yaw: npt.NDArray[np.float64] | None = None,
) -> Any:
    """A planar pose and body twist; the 3 x 3 (x, y, yaw) covariance goes into ROS's 6 x 6 (x, y, z,
    roll, pitch, yaw) at rows and columns 0, 1, 5; the rest is zero (unknown, as REP 105 allows)."""
    cov = np.zeros((6, 6))
    if pose_covariance_xy_yaw is not None:
        cov[np.ix_((0, 1, 5), (0, 1, 5))] = pose_covariance_xy_yaw
    point = _cls("geometry_msgs/msg/Point")(x=x, y=y, z=0.0)
    pose = _cls("geometry_msgs/msg/Pose")(position=point, orientation=quaternion_from_yaw(yaw))
    return _cls("nav_msgs/msg/Odometry")(
        header=header(stamp_ns, frame_id),
        child_frame_id=child_frame_id,
        pose=_cls("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov.reshape(-1)),
        twist=_cls("geometry_msgs/msg/TwistWithCovariance")(
            twist=twist((vx, vy, 0.0), (0.0, 0.0, wz)), covariance=np.zeros(36)
        ),
    )


def yaw_of(quaternion: Any) -> float:
    q = quaternion
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def uint8(value: int) -> Any:
    return _cls("std_msgs/msg/UInt8")(data=value)


def joint_state(stamp_ns: int, amps: tuple[float, ...]) -> Any:
    """Currents in `effort` (A); no positions: the agent's `Arm` reports currents, not joint angles."""
    names = list(JOINT_NAMES[: len(amps)]) + [f"joint{k + 1}" for k in range(len(JOINT_NAMES), len(amps))]
    return _cls("sensor_msgs/msg/JointState")(
        header=header(stamp_ns, "arm"),
        name=names,
        position=np.zeros(0),
        velocity=np.zeros(0),
        effort=np.array(amps, dtype=np.float64),
    )


def twist_stamped(stamp_ns: int, frame_id: str, vx: float, vy: float, wz: float) -> Any:
    return _cls("geometry_msgs/msg/TwistStamped")(
        header=header(stamp_ns, frame_id), twist=twist((vx, vy, 0.0), (0.0, 0.0, wz))
    )


def arm_command(
    stamp_ns: int,
    kind: str,
    *,
    frame: str,
    linear: tuple[float, float, float],
    angular: tuple[float, float, float],
    duration_s: float,
    opening: float,
) -> Any:
    return _cls("owmm_msgs/msg/ArmCommand")(
        header=header(stamp_ns, frame),
        kind=kind,
        twist=twist(linear, angular),
        duration_s=duration_s,
        gripper_opening=opening,
    )


def can_frame(
    stamp_ns: int, can_id: int, data: bytes, *, is_tx: bool, is_extended: bool, frame_id: str = "can"
) -> Any:
    return _cls("owmm_msgs/msg/CanFrame")(
        header=header(stamp_ns, frame_id),
        id=can_id,
        is_extended=is_extended,
        is_tx=is_tx,
        data=np.frombuffer(data, dtype=np.uint8).copy(),
    )


def event(stamp_ns: int, kind: str, payload: Mapping[str, object]) -> Any:
    body = json.dumps(payload, sort_keys=True, default=_plain)
    return _cls("owmm_msgs/msg/Event")(header=header(stamp_ns, ""), kind=kind, json=body)


def _plain(value: object) -> object:
    """JSON for what `json` does not know: numpy scalars and arrays, enums (by name)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    name = getattr(value, "name", None)
    if isinstance(name, str):
        return name
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class StaticTransform(NamedTuple):
    """A calibrated rigid transform, parent <- child (4 x 4, p_parent = T p_child)."""

    parent: str
    child: str
    matrix: npt.NDArray[np.float64]


def tf_message(stamp_ns: int, transforms: tuple[StaticTransform, ...]) -> Any:
    out = []
    for t in transforms:
        T = np.asarray(t.matrix, dtype=np.float64)
        qx, qy, qz, qw = quaternion_from_matrix(T[:3, :3])
        out.append(
            _cls("geometry_msgs/msg/TransformStamped")(
                header=header(stamp_ns, t.parent),
                child_frame_id=t.child,
                transform=_cls("geometry_msgs/msg/Transform")(
                    translation=_vector3(*(float(v) for v in T[:3, 3])),
                    rotation=_cls("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return _cls("tf2_msgs/msg/TFMessage")(transforms=out)


def quaternion_from_matrix(R: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0 (Shepperd's method: stable for every rotation)."""
    trace = float(np.trace(R))
    diag = np.diag(R)
    if trace >= diag.max():
        w = math.sqrt(max(0.0, 1.0 + trace)) / 2.0
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    else:
        i = int(np.argmax(diag))
        j, k = (i + 1) % 3, (i + 2) % 3
        q = [0.0, 0.0, 0.0]
        q[i] = math.sqrt(max(0.0, 1.0 + R[i, i] - R[j, j] - R[k, k])) / 2.0
        q[j] = (R[j, i] + R[i, j]) / (4 * q[i])
        q[k] = (R[k, i] + R[i, k]) / (4 * q[i])
        w = (R[k, j] - R[j, k]) / (4 * q[i])
        x, y, z = q
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)
