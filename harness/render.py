"""The simulated D435: a pinhole camera on the mast, RGB, metric depth with D435-like noise, labels.

Depth noise follows the stereo error model sigma_z = z^2 * subpixel / (f * baseline) with the
D435's 50 mm baseline and the focal length of its depth imager (not of the rendered image), plus
dropouts inside the minimum range and at random (about 1 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as p

from agent.camera.interface import CameraIntrinsics
from harness.world import SimWorld

# Segmentation labels of `render_rgbd`.
LABELS = {"background": 0, "robot": 1, "frame": 2, "leaf": 3, "handle": 4}


# The D435 depth imager at 640 x 480 with its nominal 87 deg horizontal field of view:
# f = (640 / 2) / tan(87 deg / 2) = 337.2 px, so sigma_z = 0.08 z^2 / (337.2 * 0.05) = 0.0047 z^2.
# (A factory-calibrated unit reports fx of about 383 px at 640 x 480, 0.0042 z^2: the nominal field of
# view errs on the noisy side.)
D435_DEPTH_WIDTH_PX = 640
D435_DEPTH_HFOV_RAD = math.radians(87.0)
D435_DEPTH_FOCAL_PX = (D435_DEPTH_WIDTH_PX / 2.0) / math.tan(D435_DEPTH_HFOV_RAD / 2.0)


@dataclass(frozen=True, kw_only=True)
class CameraModel:
    """The rendered view (`intrinsics`) and the depth noise of the sensor behind it.

    The D435 matches stereo on its own imagers at 640 x 480 or more and is then resampled to the
    stream: the noise takes `depth_focal_px` (the depth computation's focal length), never the render's
    fx, which at 128 px would make the noise about 3.6 x too large.
    """

    intrinsics: CameraIntrinsics
    near: float = 0.1
    far: float = 10.0
    baseline: float = 0.050  # m, D435 stereo baseline
    subpixel: float = 0.08  # px, D435 subpixel RMS
    min_range: float = 0.28  # m, minimum depth at the default resolution
    dropout: float = 0.01
    depth_focal_px: float = D435_DEPTH_FOCAL_PX  # px, focal length of the stereo depth computation

    def __post_init__(self) -> None:
        if not (math.isfinite(self.depth_focal_px) and self.depth_focal_px > 0.0):
            raise ValueError(f"depth_focal_px = {self.depth_focal_px!r}: expected a positive focal length")

    @property
    def depth_noise_per_m2(self) -> float:
        """k in sigma_z = k z^2: subpixel / (f baseline), in 1/m."""
        return self.subpixel / (self.depth_focal_px * self.baseline)

    @staticmethod
    def d435_like(size: int) -> CameraModel:
        """A square crop of the D435 colour view: 69 deg horizontal field of view.

        The principal point is where TinyRenderer's symmetric frustum puts it, (W / 2, H / 2 - 1) in
        OpenCV's convention (measured by the perception tests; calibration/sim/camera.toml agrees).
        """
        f = (size / 2.0) / math.tan(math.radians(69.0) / 2.0)
        cx, cy = size / 2.0, size / 2.0 - 1.0
        return CameraModel(intrinsics=CameraIntrinsics(width=size, height=size, fx=f, fy=f, cx=cx, cy=cy))


def camera_pose_world(world: SimWorld) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Eye position and forward unit vector of the camera in the world."""
    bp = world.base_pose
    mx, my, mz = world.config.camera_mount
    c, s = math.cos(bp.yaw), math.sin(bp.yaw)
    eye = np.array([bp.x + c * mx - s * my, bp.y + s * mx + c * my, mz])
    pitch = world.config.camera_pitch
    forward = np.array([c * math.cos(pitch), s * math.cos(pitch), -math.sin(pitch)])
    return eye, forward


def render_rgbd(
    world: SimWorld, model: CameraModel, rng: np.random.Generator | None
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], npt.NDArray[np.int32]]:
    """One RGB, depth (m, 0 = no return) and label image from the camera's current pose."""
    k = model.intrinsics
    eye, forward = camera_pose_world(world)
    view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), [0.0, 0.0, 1.0])
    fov_v = math.degrees(2.0 * math.atan(k.height / 2.0 / k.fy))
    proj = p.computeProjectionMatrixFOV(fov_v, k.width / k.height, model.near, model.far)
    _, _, rgba, zbuf, seg = p.getCameraImage(
        k.width,
        k.height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=world.cid,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3].copy()
    zb = np.asarray(zbuf, dtype=np.float64).reshape(k.height, k.width)
    # Linearise the OpenGL depth buffer: z = f n / (f - (f - n) d).
    depth = model.far * model.near / (model.far - (model.far - model.near) * zb)
    if rng is not None:
        sigma = depth**2 * model.depth_noise_per_m2  # sigma_z = z^2 subpixel / (f_depth baseline)
        depth = depth + rng.standard_normal(depth.shape) * sigma
        depth[rng.random(depth.shape) < model.dropout] = 0.0
    depth[(depth < model.min_range) | (depth > model.far * 0.99)] = 0.0
    raw = np.asarray(seg, dtype=np.int64).reshape(k.height, k.width)
    body = np.where(raw >= 0, raw & ((1 << 24) - 1), -1)
    link = np.where(raw >= 0, (raw >> 24) - 1, -2)
    labels = np.zeros(raw.shape, dtype=np.int32)
    labels[(body == world.arm) | (body == world.base_body)] = LABELS["robot"]
    obj = body == world.obj
    labels[obj] = LABELS["frame"]
    labels[obj & (link == world.leaf_link)] = LABELS["leaf"]
    if world.handle_link != world.leaf_link:  # a handle in the leaf's own mesh has no label of its own
        labels[obj & (link == world.handle_link)] = LABELS["handle"]
    return rgb, depth.astype(np.float32), labels
