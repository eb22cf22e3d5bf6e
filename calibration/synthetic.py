"""Synthetic checkerboard views rendered with known intrinsics and poses, to check the calibration maths.

The board's squares are projected with OpenCV's camera model (distortion included) and filled on a
supersampled canvas, then averaged down, so corner positions are exact to well under a tenth of a pixel.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import CameraIntrinsics
from agent.perception.geometry import Transform, invert_transform, make_transform, quaternion_to_rotation
from calibration.board import Checkerboard

BACKGROUND = 90
WHITE = 235
BLACK = 25


class SyntheticRig(NamedTuple):
    """A camera with known intrinsics watching a board held by the arm: the ground truth of a synthetic
    calibration (the camera looks down and forward from 1.2 m over the base, eye-to-hand)."""

    intrinsics: CameraIntrinsics
    board: Checkerboard
    T_base_arm: Transform
    T_base_cam: Transform
    T_gripper_board: Transform


def standard_rig() -> SyntheticRig:
    """The D435-like rig the calibration tests and the perception benchmark both recover."""
    return SyntheticRig(
        intrinsics=CameraIntrinsics(
            width=640,
            height=480,
            fx=612.3,
            fy=611.1,
            cx=321.7,
            cy=238.2,
            distortion=(0.06, -0.12, 0.0005, -0.0003, 0.0),
        ),
        board=Checkerboard(cols=9, rows=6, square_m=0.03),
        T_base_arm=make_transform(np.eye(3), np.array([0.1, 0.0, 0.45])),
        T_base_cam=make_transform(
            quaternion_to_rotation((-0.5963678, 0.5963678, -0.3799282, 0.3799282)), np.array([0.25, 0.0, 1.2])
        ),
        T_gripper_board=make_transform(
            quaternion_to_rotation((0.0, 0.0, 0.1, 0.995)), np.array([0.0, -0.05, 0.08])
        ),
    )


def _project(
    points: npt.NDArray[np.float64], T_cam_board: Transform, intrinsics: CameraIntrinsics
) -> npt.NDArray[np.float64]:
    rvec, _ = cv2.Rodrigues(T_cam_board[:3, :3])
    dist = np.array(intrinsics.distortion, dtype=np.float64)
    uv, _ = cv2.projectPoints(points, rvec, T_cam_board[:3, 3], intrinsics.matrix(), dist)
    return uv.reshape(-1, 2)


def render_board(
    intrinsics: CameraIntrinsics,
    T_cam_board: Transform,
    board: Checkerboard,
    *,
    rng: np.random.Generator,
    supersample: int = 4,
    noise_sigma: float = 2.0,
) -> npt.NDArray[np.uint8]:
    """A grey image of the board seen by the camera, with Gaussian pixel noise."""
    s = supersample
    canvas = np.full((intrinsics.height * s, intrinsics.width * s), BACKGROUND, np.uint8)
    shift = 4

    def fill(corners_sq: list[tuple[float, float]], value: int) -> None:
        pts = np.array([[x * board.square_m, y * board.square_m, 0.0] for x, y in corners_sq])
        uv = _project(pts, T_cam_board, intrinsics)
        big = (uv + 0.5) * s - 0.5  # pixel centres of the supersampled canvas
        cv2.fillConvexPoly(canvas, np.round(big * (1 << shift)).astype(np.int32), value, cv2.LINE_AA, shift)

    # white board with a one-square margin around the outer squares, then the black squares
    x0, y0, x1, y1 = -2.0, -2.0, board.cols + 1.0, board.rows + 1.0
    steps = 8  # subdivide the outline so distortion bends it
    outline = (
        [(x0 + (x1 - x0) * k / steps, y0) for k in range(steps)]
        + [(x1, y0 + (y1 - y0) * k / steps) for k in range(steps)]
        + [(x1 - (x1 - x0) * k / steps, y1) for k in range(steps)]
        + [(x0, y1 - (y1 - y0) * k / steps) for k in range(steps)]
    )
    fill(outline, WHITE)
    for j in range(-1, board.rows):
        for i in range(-1, board.cols):
            if (i + j) % 2 == 0:
                fill([(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)], BLACK)
    image = cv2.resize(canvas, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA).astype(
        np.float64
    )
    image += rng.normal(scale=noise_sigma, size=image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _rotation(axis: npt.NDArray[np.float64], angle: float) -> npt.NDArray[np.float64]:
    R, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)
    return np.asarray(R, dtype=np.float64)


def random_board_pose(
    intrinsics: CameraIntrinsics,
    board: Checkerboard,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (0.35, 0.8),
    max_tilt_rad: float = math.radians(40.0),
    margin_px: float = 25.0,
) -> Transform:
    """A T_cam_board that shows the whole board (plus margin) in the image, tilted up to `max_tilt_rad`."""
    centre_board = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    outline = (
        np.array(
            [
                [-2, -2, 0],
                [board.cols + 1, -2, 0],
                [board.cols + 1, board.rows + 1, 0],
                [-2, board.rows + 1, 0],
            ],
            dtype=np.float64,
        )
        * board.square_m
    )
    for _ in range(1000):
        z = rng.uniform(*distance_m)
        u = rng.uniform(0.3, 0.7) * intrinsics.width
        v = rng.uniform(0.3, 0.7) * intrinsics.height
        centre_cam = np.array(
            [(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z]
        )
        tilt_axis = np.array([rng.normal(), rng.normal(), 0.0])
        R = _rotation(tilt_axis, rng.uniform(0.0, max_tilt_rad)) @ _rotation(
            np.array([0.0, 0.0, 1.0]), rng.uniform(-0.4, 0.4)
        )
        T = make_transform(R, centre_cam - R @ centre_board)
        corners_cam = outline @ R.T + T[:3, 3]
        if np.any(corners_cam[:, 2] < 0.1):
            continue
        uv = _project(outline, T, intrinsics)
        inside = (
            (uv[:, 0] > margin_px)
            & (uv[:, 0] < intrinsics.width - margin_px)
            & (uv[:, 1] > margin_px)
            & (uv[:, 1] < intrinsics.height - margin_px)
        )
        if inside.all():
            return T
    raise RuntimeError("no board pose fits in the image: the board is too big for this camera")


def perturb(
    T: Transform, rng: np.random.Generator, *, translation_sigma_m: float, rotation_sigma_rad: float
) -> Transform:
    """`T` with a small random rotation and translation error (an arm's repeatability)."""
    R = _rotation(rng.normal(size=3), abs(rng.normal(scale=rotation_sigma_rad)))
    return make_transform(R @ T[:3, :3], T[:3, 3] + rng.normal(scale=translation_sigma_m, size=3))


def handeye_arm_poses(
    intrinsics: CameraIntrinsics,
    *,
    board: Checkerboard,
    T_arm_cam: Transform,
    T_gripper_board: Transform,
    count: int,
    rng: np.random.Generator,
) -> list[tuple[Transform, Transform]]:
    """`count` (T_arm_gripper, T_cam_board) pairs that show the gripper-borne board to the camera."""
    poses = []
    for _ in range(count):
        T_cam_board = random_board_pose(intrinsics, board, rng, distance_m=(0.45, 0.9))
        T_arm_gripper = T_arm_cam @ T_cam_board @ invert_transform(T_gripper_board)
        poses.append((T_arm_gripper, T_cam_board))
    return poses
