"""Camera intrinsics from checkerboard views (OpenCV `calibrateCamera`), with per-view residuals."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from agent.camera.interface import CameraIntrinsics
from agent.errors import DataError
from calibration.board import Checkerboard, detect_corners


@dataclass(frozen=True)
class IntrinsicsResult:
    intrinsics: CameraIntrinsics
    reprojection_rms_px: float
    per_view_rms_px: tuple[float, ...]
    used_views: tuple[int, ...]  # indices of the input images the board was found in


def reprojection_rms(
    object_points: npt.NDArray[np.float64],
    corners: npt.NDArray[np.float64],
    rvec: npt.NDArray[np.float64],
    tvec: npt.NDArray[np.float64],
    intrinsics: CameraIntrinsics,
) -> float:
    """RMS distance in px between detected corners and the board projected with the model."""
    uv, _ = cv2.projectPoints(object_points, rvec, tvec, intrinsics.matrix(), np.array(intrinsics.distortion))
    return float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - corners) ** 2, axis=1))))


def calibrate_intrinsics(
    images: Sequence[npt.NDArray[np.uint8]], board: Checkerboard, *, min_views: int = 6, fix_k3: bool = True
) -> IntrinsicsResult:
    """Detect the board in each grey image and fit K and the distortion (k1 k2 p1 p2 k3).

    `fix_k3` holds k3 at 0: the D435's colour lens needs no sixth-order term, and a free k3 trades off
    against the focal length when the views do not reach the image corners.

    `DataError` with fewer than `min_views` usable views or images of different sizes.
    """
    if not images:
        raise DataError("no images to calibrate from")
    height, width = images[0].shape[:2]
    object_points, image_points, used = [], [], []
    for index, image in enumerate(images):
        if image.shape[:2] != (height, width):
            raise DataError(f"image {index} is {image.shape[:2]}, the first is {(height, width)}")
        corners = detect_corners(image, board)
        if corners is not None:
            object_points.append(board.object_points().astype(np.float32))
            image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
            used.append(index)
    if len(used) < min_views:
        raise DataError(
            f"the board was found in {len(used)} of {len(images)} images: need at least {min_views}"
        )
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        object_points, image_points, (width, height), None, None, flags=cv2.CALIB_FIX_K3 if fix_k3 else 0
    )
    intrinsics = CameraIntrinsics(
        width=width,
        height=height,
        fx=float(K[0, 0]),
        fy=float(K[1, 1]),
        cx=float(K[0, 2]),
        cy=float(K[1, 2]),
        distortion=tuple(float(c) for c in np.ravel(dist)),
    )
    per_view = tuple(
        reprojection_rms(
            board.object_points(),
            image_points[k].reshape(-1, 2).astype(np.float64),
            rvecs[k],
            tvecs[k],
            intrinsics,
        )
        for k in range(len(used))
    )
    return IntrinsicsResult(
        intrinsics=intrinsics,
        reprojection_rms_px=float(rms),
        per_view_rms_px=per_view,
        used_views=tuple(used),
    )
