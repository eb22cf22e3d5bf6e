"""Camera-to-base extrinsic by eye-to-hand calibration: the camera is fixed on the robot's frame and a
checkerboard rides on the gripper. Solved with OpenCV `calibrateHandEye` (given the inverted arm poses,
it returns the camera's pose in the arm base frame), then moved into the mobile base frame through the
arm's fixed mount `T_base_arm`.

Per view: the arm's forward kinematics `T_arm_gripper` and the board seen by the camera `T_cam_board`
(solvePnP). The chain that must close is `T_cam_board = T_cam_arm · T_arm_gripper · T_gripper_board`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import CameraIntrinsics
from agent.errors import DataError
from agent.perception.geometry import Transform, invert_transform, make_transform, rotation_angle
from calibration.board import Checkerboard, detect_corners

METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


@dataclass(frozen=True)
class HandEyeView:
    T_arm_gripper: Transform  # from the arm's forward kinematics
    T_cam_board: Transform  # from solvePnP on the detected corners
    corners: npt.NDArray[np.float64]  # N x 2 detected corners, for the reprojection residual


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    T_base_cam: Transform
    T_gripper_board: Transform
    translation_rms_m: float  # closure of the chain over the views
    rotation_rms_rad: float
    reprojection_rms_px: float  # corners against the board projected through the whole chain
    views: int


def board_pose(
    gray: npt.NDArray[np.uint8], board: Checkerboard, intrinsics: CameraIntrinsics
) -> tuple[Transform, npt.NDArray[np.float64]] | None:
    """T_cam_board and the corners, or None where the board is not in the image."""
    corners = detect_corners(gray, board)
    if corners is None:
        return None
    ok, rvec, tvec = cv2.solvePnP(
        board.object_points(),
        corners,
        intrinsics.matrix(),
        np.array(intrinsics.distortion),
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        return None
    R, _ = cv2.Rodrigues(rvec)
    return make_transform(R, tvec.ravel()), corners


def _mean_rotation(rotations: Sequence[npt.NDArray[np.float64]]) -> npt.NDArray[np.float64]:
    """The rotation nearest the sum (chordal L2 mean): R = U diag(1, 1, det) Vᵀ of svd(Σ R_i)."""
    U, _, Vt = np.linalg.svd(np.sum(rotations, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    result: npt.NDArray[np.float64] = U @ D @ Vt
    return result


def calibrate_eye_to_hand(
    views: Sequence[HandEyeView],
    board: Checkerboard,
    intrinsics: CameraIntrinsics,
    *,
    T_base_arm: Transform | None = None,
    method: str = "park",
    min_views: int = 5,
) -> HandEyeResult:
    """Solve T_arm_cam, then T_gripper_board as the mean over views, and measure the chain's closure."""
    if len(views) < min_views:
        raise DataError(f"{len(views)} hand-eye views: need at least {min_views} with distinct orientations")
    if method not in METHODS:
        raise DataError(f"hand-eye method {method!r}: expected one of {sorted(METHODS)}")
    T_gripper_arm = [invert_transform(v.T_arm_gripper) for v in views]
    R_cam_arm_inv, t_cam_arm_inv = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_gripper_arm],
        [T[:3, 3] for T in T_gripper_arm],
        [v.T_cam_board[:3, :3] for v in views],
        [v.T_cam_board[:3, 3] for v in views],
        method=METHODS[method],
    )
    T_arm_cam = make_transform(np.asarray(R_cam_arm_inv), np.asarray(t_cam_arm_inv).ravel())
    T_cam_arm = invert_transform(T_arm_cam)
    # T_gripper_board = T_gripper_arm · T_arm_cam · T_cam_board, averaged over the views
    estimates = [T_gripper_arm[k] @ T_arm_cam @ v.T_cam_board for k, v in enumerate(views)]
    T_gripper_board = make_transform(
        _mean_rotation([T[:3, :3] for T in estimates]), np.mean([T[:3, 3] for T in estimates], axis=0)
    )
    translation_sq, rotation_sq, pixel_sq, pixel_count = 0.0, 0.0, 0.0, 0
    object_points = board.object_points()
    for v in views:
        predicted = T_cam_arm @ v.T_arm_gripper @ T_gripper_board
        translation_sq += float(np.sum((predicted[:3, 3] - v.T_cam_board[:3, 3]) ** 2))
        rotation_sq += rotation_angle(predicted[:3, :3].T @ v.T_cam_board[:3, :3]) ** 2
        rvec, _ = cv2.Rodrigues(predicted[:3, :3])
        uv, _ = cv2.projectPoints(
            object_points, rvec, predicted[:3, 3], intrinsics.matrix(), np.array(intrinsics.distortion)
        )
        pixel_sq += float(np.sum((uv.reshape(-1, 2) - v.corners) ** 2))
        pixel_count += len(v.corners)
    n = len(views)
    T_base_cam = (np.eye(4) if T_base_arm is None else T_base_arm) @ T_arm_cam
    return HandEyeResult(
        T_base_cam=T_base_cam,
        T_gripper_board=T_gripper_board,
        translation_rms_m=math.sqrt(translation_sq / n),
        rotation_rms_rad=math.sqrt(rotation_sq / n),
        reprojection_rms_px=math.sqrt(pixel_sq / pixel_count),
        views=n,
    )
