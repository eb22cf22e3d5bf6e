"""Rendered test scenes with known ground truth: a door, cabinet or drawer with its handle, in pybullet.

The world frame is the base frame (z up). Each scene places an articulated object's front (door slab,
cabinet door, drawer front) facing the robot, a handle on it, a floor, and a camera looking at the
handle from a given distance and angle off the door normal. It renders RGB, depth and the
segmentation buffer with TinyRenderer and applies a D435-like depth noise model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import pybullet as pb

from agent.camera.interface import CameraIntrinsics, RGBDFrame

Category = Literal["A", "B", "C", "D"]  # lever door, knob door, cabinet door, drawer
CATEGORIES: tuple[Category, ...] = ("A", "B", "C", "D")

NEAR_M = 0.05
FAR_M = 6.0
D435_NOISE_PER_M2 = 0.0042  # sigma_z = k z²: subpixel 0.08 / (f 383 px * baseline 0.05 m)


def d435_intrinsics(width: int = 640, height: int = 480) -> CameraIntrinsics:
    """The D435 colour stream's pinhole model at this size (69 x 42 degrees at 640 x 480, scaled)."""
    scale = width / 640.0
    return CameraIntrinsics(
        width=width,
        height=height,
        fx=615.0 * scale,
        fy=615.0 * scale,
        cx=(width - 1) / 2,
        cy=(height - 1) / 2,
    )


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth in the world (= base) frame."""

    T_base_cam: npt.NDArray[np.float64]
    p_base_handle: npt.NDArray[np.float64]  # centre of the handle's outermost face
    n_base_door: npt.NDArray[np.float64]  # the door's front normal, towards the robot
    door_ids: tuple[int, ...]
    handle_ids: tuple[int, ...]
    floor_ids: tuple[int, ...]


@dataclass(frozen=True)
class RenderedScene:
    frame: RGBDFrame  # with noisy depth
    clean_depth_m: npt.NDArray[np.float32]
    labels: npt.NDArray[np.int32]
    truth: SceneTruth

    @property
    def door_mask(self) -> npt.NDArray[np.bool_]:
        return np.isin(self.labels, self.truth.door_ids)

    @property
    def handle_mask(self) -> npt.NDArray[np.bool_]:
        return np.isin(self.labels, self.truth.handle_ids)


def look_at(position: npt.NDArray[np.float64], target: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """T_world_cam for an OpenCV camera (x right, y down, z forward) at `position` looking at `target`."""
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = position
    return T


# TinyRenderer samples half a pixel off OpenGL's pixel centres: measured, a symmetric frustum puts the
# principal point at (W / 2, H / 2 - 1) in OpenCV's convention, not ((W - 1) / 2, (H - 1) / 2).
TINY_RENDERER_OFFSET_PX = (0.5, -0.5)


def gl_projection(intrinsics: CameraIntrinsics, near: float = NEAR_M, far: float = FAR_M) -> list[float]:
    """OpenGL projection (column-major) with which TinyRenderer draws a point at the pixel where
    OpenCV's pinhole model with `intrinsics` projects it."""
    W, H = intrinsics.width, intrinsics.height
    cx = intrinsics.cx - TINY_RENDERER_OFFSET_PX[0]
    cy = intrinsics.cy - TINY_RENDERER_OFFSET_PX[1]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intrinsics.fx / W
    P[0, 2] = 1.0 - (2.0 * cx + 1.0) / W
    P[1, 1] = 2.0 * intrinsics.fy / H
    P[1, 2] = (2.0 * cy + 1.0) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return [float(v) for v in P.T.flatten()]


def gl_view(T_world_cam: npt.NDArray[np.float64]) -> list[float]:
    T_world_gl = T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL looks down -z with y up
    return [float(v) for v in np.linalg.inv(T_world_gl).T.flatten()]


def render(
    client: int, T_world_cam: npt.NDArray[np.float64], intrinsics: CameraIntrinsics
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], npt.NDArray[np.int32]]:
    """RGB, metric depth (z along the optical axis, 0 where nothing) and body ids (-1 for none)."""
    _, _, rgba, depth_buffer, seg = pb.getCameraImage(
        intrinsics.width,
        intrinsics.height,
        viewMatrix=gl_view(T_world_cam),
        projectionMatrix=gl_projection(intrinsics),
        renderer=pb.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    shape = (intrinsics.height, intrinsics.width)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[:, :, :3].copy()
    d = np.asarray(depth_buffer, dtype=np.float64).reshape(shape)
    z = FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * d)  # invert the GL depth buffer
    labels = np.asarray(seg, dtype=np.int32).reshape(shape)
    z[labels < 0] = 0.0
    return rgb, z.astype(np.float32), labels


def d435_noise(
    depth_m: npt.NDArray[np.float32], rng: np.random.Generator, *, noise_per_m2: float = D435_NOISE_PER_M2
) -> npt.NDArray[np.float32]:
    """Axial noise sigma = k z², 1 mm quantisation, 1 % random dropouts, dropouts at depth edges (the
    stereo matcher fails on occlusion boundaries) and nothing under the 0.28 m minimum range."""
    z = depth_m.astype(np.float64)
    noisy = z + rng.normal(size=z.shape) * noise_per_m2 * z**2
    noisy = np.round(noisy * 1000.0) / 1000.0
    gy, gx = np.gradient(z)
    edge = (np.abs(gx) + np.abs(gy)) > 0.03
    drop = (rng.random(z.shape) < 0.01) | (edge & (rng.random(z.shape) < 0.5)) | (z < 0.28)
    noisy[drop | (z <= 0.0)] = 0.0
    return noisy.astype(np.float32)


def _box(
    client: int, half: tuple[float, float, float], pos: npt.NDArray[np.float64], yaw: float, rgba: list[float]
) -> int:
    orn = pb.getQuaternionFromEuler([0.0, 0.0, yaw])
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
    return int(pb.createMultiBody(0, -1, vis, [float(v) for v in pos], orn, physicsClientId=client))


def _cylinder_x(client: int, radius: float, length: float, pos: npt.NDArray[np.float64], yaw: float) -> int:
    """A cylinder whose axis is the object's local x (the door normal)."""
    orn = pb.getQuaternionFromEuler([0.0, math.pi / 2, yaw])
    vis = pb.createVisualShape(
        pb.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=[0.8, 0.7, 0.2, 1], physicsClientId=client
    )
    return int(pb.createMultiBody(0, -1, vis, [float(v) for v in pos], orn, physicsClientId=client))


def build_object(client: int, category: Category, yaw: float) -> tuple[SceneTruth, npt.NDArray[np.float64]]:
    """Place the object with its front at the world origin's vertical line, facing `yaw` (its normal).

    Returns the truth without a camera (identity T_base_cam) and the handle point.
    Local axes: x along the normal (out of the front), y to the side, z up.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def world(p_local: tuple[float, float, float]) -> npt.NDArray[np.float64]:
        return R @ np.asarray(p_local)

    floor = _box(client, (5.0, 5.0, 0.01), np.array([0.0, 0.0, -0.01]), 0.0, [0.5, 0.5, 0.5, 1])
    wood = [0.6, 0.4, 0.25, 1.0]
    metal = [0.8, 0.8, 0.85, 1.0]
    door_ids: list[int] = []
    handle_ids: list[int] = []
    if category in ("A", "B"):  # a door in a wall, the handle at 1 m
        thick = 0.04
        door_ids.append(_box(client, (thick / 2, 0.45, 1.0), world((-thick / 2, 0.0, 1.0)), yaw, wood))
        for side in (-1.0, 1.0):  # wall either side, 2 cm back from the door face
            _box(client, (0.05, 0.5, 1.2), world((-0.07, side * 0.97, 1.2)), yaw, [0.9, 0.9, 0.85, 1])
        handle_y, handle_z = -0.35, 1.0
        if category == "A":  # lever: a stem and a bar in front of it
            handle_ids.append(
                _box(client, (0.025, 0.01, 0.01), world((0.025, handle_y, handle_z)), yaw, metal)
            )
            bar_centre = (0.06, handle_y + 0.05, handle_z)
            handle_ids.append(_box(client, (0.01, 0.07, 0.012), world(bar_centre), yaw, metal))
            p_handle = world((0.07, bar_centre[1], handle_z))
        else:  # knob: a cylinder along the normal
            handle_ids.append(_cylinder_x(client, 0.03, 0.06, world((0.03, handle_y, handle_z)), yaw))
            p_handle = world((0.06, handle_y, handle_z))
    elif category == "C":  # a cabinet door on a cabinet body, a vertical bar handle
        _box(client, (0.25, 0.3, 0.4), world((-0.27, 0.0, 0.4)), yaw, [0.95, 0.95, 0.9, 1])
        door_ids.append(_box(client, (0.01, 0.28, 0.35), world((-0.01, 0.0, 0.42)), yaw, wood))
        for z in (0.36, 0.54):
            handle_ids.append(_box(client, (0.015, 0.008, 0.008), world((0.015, -0.22, z)), yaw, metal))
        handle_ids.append(_box(client, (0.008, 0.012, 0.12), world((0.038, -0.22, 0.45)), yaw, metal))
        p_handle = world((0.046, -0.22, 0.45))
    else:  # drawer front in a cabinet body, a horizontal bar handle
        _box(client, (0.25, 0.3, 0.35), world((-0.27, 0.0, 0.35)), yaw, [0.95, 0.95, 0.9, 1])
        door_ids.append(_box(client, (0.01, 0.28, 0.1), world((-0.01, 0.0, 0.58)), yaw, wood))
        for y in (-0.08, 0.08):
            handle_ids.append(_box(client, (0.015, 0.008, 0.008), world((0.015, y, 0.6)), yaw, metal))
        handle_ids.append(_box(client, (0.008, 0.12, 0.012), world((0.038, 0.0, 0.6)), yaw, metal))
        p_handle = world((0.046, 0.0, 0.6))
    truth = SceneTruth(
        T_base_cam=np.eye(4),
        p_base_handle=p_handle,
        n_base_door=R[:, 0].copy(),
        door_ids=tuple(door_ids),
        handle_ids=tuple(handle_ids),
        floor_ids=(floor,),
    )
    return truth, p_handle


def render_scene(
    category: Category,
    *,
    distance_m: float,
    angle_rad: float,
    seed: int,
    intrinsics: CameraIntrinsics | None = None,
    camera_height_m: float = 1.25,
    noise: bool = True,
) -> RenderedScene:
    """One frame of `category` seen from `distance_m` (to the handle, horizontally) at `angle_rad` off
    the door normal, the camera aimed near the handle with a seeded jitter so it is not always centred."""
    intrinsics = intrinsics or d435_intrinsics()
    rng = np.random.default_rng(seed)
    client = pb.connect(pb.DIRECT)
    try:
        yaw = float(rng.uniform(-math.pi, math.pi))
        truth, p_handle = build_object(client, category, yaw)
        view_dir = np.array([math.cos(yaw + angle_rad), math.sin(yaw + angle_rad), 0.0])
        position = p_handle + distance_m * view_dir
        position[2] = camera_height_m
        aim = p_handle + rng.uniform(-0.08, 0.08, size=3)
        T_world_cam = look_at(position, aim)
        rgb, depth, labels = render(client, T_world_cam, intrinsics)
    finally:
        pb.disconnect(client)
    noisy = d435_noise(depth, rng) if noise else depth
    frame = RGBDFrame(stamp_ns=seed, seq=seed, rgb=rgb, depth_m=noisy, intrinsics=intrinsics)
    truth = SceneTruth(
        T_base_cam=T_world_cam,
        p_base_handle=truth.p_base_handle,
        n_base_door=truth.n_base_door,
        door_ids=truth.door_ids,
        handle_ids=truth.handle_ids,
        floor_ids=truth.floor_ids,
    )
    return RenderedScene(frame=frame, clean_depth_m=depth, labels=labels, truth=truth)
