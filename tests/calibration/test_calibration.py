"""Intrinsics and eye-to-hand extrinsic recovered from synthetic checkerboard views with known truth,
the validation that refuses to save, and the `owmm calib` commands end to end."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics
from agent.cli import main as owmm
from agent.perception.calibration_files import (
    CalibrationResiduals,
    CameraCalibration,
    load_camera_calibration,
)
from agent.perception.geometry import (
    invert_transform,
    rotation_angle,
    rotation_to_quaternion,
)
from calibration.board import detect_corners
from calibration.handeye import HandEyeView, board_pose, calibrate_eye_to_hand
from calibration.intrinsics import calibrate_intrinsics
from calibration.synthetic import handeye_arm_poses, perturb, random_board_pose, render_board, standard_rig
from calibration.validate import CalibrationRejectedError, ValidationBounds, save_if_valid

pytestmark = pytest.mark.unit

TRUE_K, BOARD, T_BASE_ARM, T_BASE_CAM, T_GRIPPER_BOARD = standard_rig()


@pytest.fixture(scope="module")
def intrinsic_images() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [render_board(TRUE_K, random_board_pose(TRUE_K, BOARD, rng), BOARD, rng=rng) for _ in range(12)]


@pytest.fixture(scope="module")
def handeye_views() -> list[tuple[np.ndarray, np.ndarray]]:
    """(image, reported T_arm_gripper with arm repeatability noise) per view."""
    rng = np.random.default_rng(1)
    T_arm_cam = invert_transform(T_BASE_ARM) @ T_BASE_CAM
    poses = handeye_arm_poses(
        TRUE_K, board=BOARD, T_arm_cam=T_arm_cam, T_gripper_board=T_GRIPPER_BOARD, count=12, rng=rng
    )
    return [
        (
            render_board(TRUE_K, T_cam_board, BOARD, rng=rng),
            perturb(T_arm_gripper, rng, translation_sigma_m=0.0002, rotation_sigma_rad=math.radians(0.02)),
        )
        for T_arm_gripper, T_cam_board in poses
    ]


def _views(handeye_views: list[tuple[np.ndarray, np.ndarray]], K: CameraIntrinsics) -> list[HandEyeView]:
    views = []
    for image, T_arm_gripper in handeye_views:
        seen = board_pose(image, BOARD, K)
        assert seen is not None
        views.append(HandEyeView(T_arm_gripper=T_arm_gripper, T_cam_board=seen[0], corners=seen[1]))
    return views


def test_corners_are_found_in_a_rendered_view(intrinsic_images: list[np.ndarray]) -> None:
    corners = detect_corners(intrinsic_images[0], BOARD)
    assert corners is not None
    assert corners.shape == (54, 2)


def test_no_corners_in_a_blank_image() -> None:
    assert detect_corners(np.full((480, 640), 128, np.uint8), BOARD) is None


def test_intrinsics_are_recovered_within_half_a_percent(intrinsic_images: list[np.ndarray]) -> None:
    result = calibrate_intrinsics(intrinsic_images, BOARD)
    assert abs(result.intrinsics.fx / TRUE_K.fx - 1.0) < 0.005
    assert abs(result.intrinsics.fy / TRUE_K.fy - 1.0) < 0.005
    assert abs(result.intrinsics.cx - TRUE_K.cx) < 3.0
    assert result.reprojection_rms_px < 0.3


def test_hand_eye_recovers_the_camera_mount(handeye_views: list[tuple[np.ndarray, np.ndarray]]) -> None:
    result = calibrate_eye_to_hand(_views(handeye_views, TRUE_K), BOARD, TRUE_K, T_base_arm=T_BASE_ARM)
    assert np.linalg.norm(result.T_base_cam[:3, 3] - T_BASE_CAM[:3, 3]) < 0.005
    assert math.degrees(rotation_angle(T_BASE_CAM[:3, :3].T @ result.T_base_cam[:3, :3])) < 0.5
    assert result.translation_rms_m < 0.005


def test_validation_refuses_to_save_a_calibration_over_its_bounds(tmp_path: Path) -> None:
    calibration = CameraCalibration(
        intrinsics=TRUE_K,
        T_base_cam=T_BASE_CAM,
        residuals=CalibrationResiduals(
            reprojection_rms_px=0.2, handeye_translation_rms_m=0.012, handeye_rotation_rms_rad=0.001
        ),
    )
    with pytest.raises(CalibrationRejectedError, match="translation"):
        save_if_valid(tmp_path / "camera.toml", calibration, ValidationBounds())
    assert not (tmp_path / "camera.toml").exists()


def test_validation_refuses_to_save_a_nan_residual(tmp_path: Path) -> None:
    # NaN compares False with every bound: a check written as `value > bound` would let it through.
    calibration = CameraCalibration(
        intrinsics=TRUE_K,
        T_base_cam=T_BASE_CAM,
        residuals=CalibrationResiduals(
            reprojection_rms_px=0.2, handeye_translation_rms_m=math.nan, handeye_rotation_rms_rad=0.001
        ),
    )
    with pytest.raises(CalibrationRejectedError, match="translation"):
        save_if_valid(tmp_path / "camera.toml", calibration, ValidationBounds())
    assert not (tmp_path / "camera.toml").exists()


def test_validation_bounds_refuse_an_infinite_bound() -> None:
    with pytest.raises(ValueError, match="max_reprojection_rms_px"):
        ValidationBounds(max_reprojection_rms_px=math.inf)


def test_validation_refuses_a_calibration_without_hand_eye_residuals(tmp_path: Path) -> None:
    calibration = CameraCalibration(intrinsics=TRUE_K, T_base_cam=T_BASE_CAM)
    with pytest.raises(CalibrationRejectedError, match="not measured"):
        save_if_valid(tmp_path / "camera.toml", calibration, ValidationBounds())


def _write_views(folder: Path, handeye_views: list[tuple[np.ndarray, np.ndarray]]) -> None:
    folder.mkdir()
    entries = []
    for k, (image, T) in enumerate(handeye_views):
        cv2.imwrite(str(folder / f"view_{k:03d}.png"), image)
        q = rotation_to_quaternion(T[:3, :3])
        entries.append(
            f'[[view]]\nimage = "view_{k:03d}.png"\ntranslation_m = {[float(v) for v in T[:3, 3]]}\n'
            f"quaternion_xyzw = {list(q)}\n"
        )
    (folder / "poses.toml").write_text("\n".join(entries))


def test_calib_commands_fit_save_and_validate(
    tmp_path: Path,
    intrinsic_images: list[np.ndarray],
    handeye_views: list[tuple[np.ndarray, np.ndarray]],
    capsys: pytest.CaptureFixture[str],
) -> None:
    images = tmp_path / "intrinsic_views"
    images.mkdir()
    for k, image in enumerate(intrinsic_images):
        cv2.imwrite(str(images / f"{k:03d}.png"), image)
    _write_views(tmp_path / "views", handeye_views)
    board = ["--board", "9x6", "--square-m", "0.03"]
    assert (
        owmm(["calib", "intrinsics", "--images", str(images), "--out", str(tmp_path / "k.toml"), *board]) == 0
    )
    args = ["calib", "handeye", "--views", str(tmp_path / "views"), "--intrinsics", str(tmp_path / "k.toml")]
    arm = ["--base-arm", "0.1,0,0.45,0,0,0"]
    assert owmm([*args, "--out", str(tmp_path / "camera.toml"), *arm, *board]) == 0
    saved = load_camera_calibration(tmp_path / "camera.toml")
    assert np.linalg.norm(saved.T_base_cam[:3, 3] - T_BASE_CAM[:3, 3]) < 0.005
    assert (
        owmm(
            [
                "calib",
                "validate",
                str(tmp_path / "camera.toml"),
                "--views",
                str(tmp_path / "views"),
                *arm,
                *board,
            ]
        )
        == 0
    )
    assert "VALID" in capsys.readouterr().out


def test_calib_handeye_refuses_to_save_over_tight_bounds(
    tmp_path: Path, handeye_views: list[tuple[np.ndarray, np.ndarray]]
) -> None:
    _write_views(tmp_path / "views", handeye_views)
    (tmp_path / "k.toml").write_text(
        'format = "owmm.camera_intrinsics"\nversion = 1\nreprojection_rms_px = 0.1\n\n'
        "[intrinsics]\nwidth = 640\nheight = 480\nfx = 612.3\nfy = 611.1\ncx = 321.7\ncy = 238.2\n"
        "distortion = [0.06, -0.12, 0.0005, -0.0003, 0.0]\n"
    )
    status = owmm(
        [
            "calib",
            "handeye",
            "--views",
            str(tmp_path / "views"),
            "--intrinsics",
            str(tmp_path / "k.toml"),
            "--out",
            str(tmp_path / "camera.toml"),
            "--board",
            "9x6",
            "--square-m",
            "0.03",
            "--base-arm",
            "0.1,0,0.45,0,0,0",
            "--max-handeye-mm",
            "0.00001",
        ]
    )
    assert status == 1
    assert not (tmp_path / "camera.toml").exists()
