"""Calibration files: round trip, validation on load, the stored sim calibration, the floor self-check."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from agent.camera.interface import RGBDFrame
from agent.errors import DataError
from agent.perception.calibration_files import (
    CalibrationResiduals,
    CameraCalibration,
    calibration_to_toml,
    load_camera_calibration,
    save_camera_calibration,
)
from agent.perception.geometry import make_transform, quaternion_to_rotation
from agent.perception.self_check import ExtrinsicCheckConfig, check_extrinsic_against_floor
from tests.perception.scenes import d435_intrinsics, render_scene

pytestmark = pytest.mark.unit

SIM_CALIBRATION = Path(__file__).parents[2] / "calibration" / "sim" / "camera.toml"


def _calibration() -> CameraCalibration:
    T = make_transform(quaternion_to_rotation((0.1, -0.7, 0.2, 0.6)), np.array([0.3, -0.05, 1.1]))
    return CameraCalibration(
        intrinsics=d435_intrinsics(),
        T_base_cam=T,
        camera="test",
        residuals=CalibrationResiduals(reprojection_rms_px=0.2, handeye_translation_rms_m=0.001),
    )


def test_calibration_round_trips_through_toml(tmp_path: Path) -> None:
    original = _calibration()
    save_camera_calibration(tmp_path / "camera.toml", original)
    loaded = load_camera_calibration(tmp_path / "camera.toml")
    np.testing.assert_allclose(loaded.T_base_cam, original.T_base_cam, atol=1e-12)
    assert loaded.intrinsics == original.intrinsics
    assert loaded.residuals == original.residuals


@pytest.mark.sim
def test_stored_sim_calibration_matches_the_harness_camera() -> None:
    from harness.render import CameraModel
    from harness.world import WorldConfig

    calibration = load_camera_calibration(SIM_CALIBRATION)
    world = WorldConfig()
    model = CameraModel.d435_like(calibration.intrinsics.width)
    np.testing.assert_allclose(calibration.T_base_cam[:3, 3], world.camera_mount, atol=1e-9)
    optical_axis = calibration.T_base_cam[:3, 2]
    assert math.asin(-optical_axis[2]) == pytest.approx(world.camera_pitch, abs=1e-9)
    assert calibration.intrinsics.fx == pytest.approx(model.intrinsics.fx)
    # TinyRenderer's symmetric frustum centres at (W / 2, H / 2 - 1) (tests/perception/scenes.py)
    K = calibration.intrinsics
    assert (K.cx, K.cy) == (K.width / 2, K.height / 2 - 1)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("version = 1", "version = 99", "version"),
        ("fx = 615.0", "fx = -615.0", "focal"),
        ("quaternion_xyzw = [", "quaternion_xyzw = [2.0, ", "quaternion"),
        ('camera = "test"', 'camera = "test"\ncolour = "red"', "unknown key"),
        ("translation_m = [0.3, -0.05, 1.1]", "translation_m = [300.0, -50.0, 1100.0]", "mm"),
    ],
)
def test_a_corrupt_calibration_is_a_data_error_naming_the_problem(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    text = calibration_to_toml(_calibration())
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(DataError, match=message):
        load_camera_calibration(path)


def test_a_missing_calibration_file_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="does not exist"):
        load_camera_calibration(tmp_path / "none.toml")


@pytest.mark.sim
def test_self_check_accepts_the_true_extrinsic() -> None:
    scene = render_scene("D", distance_m=1.2, angle_rad=0.2, seed=8)
    check = check_extrinsic_against_floor(scene.frame, scene.truth.T_base_cam, ExtrinsicCheckConfig())
    assert check.status == "ok"
    assert check.tilt_error_rad < math.radians(0.5)


@pytest.mark.sim
def test_self_check_warns_about_a_bumped_camera(caplog: pytest.LogCaptureFixture) -> None:
    scene = render_scene("D", distance_m=1.2, angle_rad=0.2, seed=8)
    bump = make_transform(
        quaternion_to_rotation((math.sin(math.radians(1.5)), 0.0, 0.0, math.cos(math.radians(1.5)))),
        np.zeros(3),
    )
    with caplog.at_level(logging.WARNING):
        check = check_extrinsic_against_floor(
            scene.frame, scene.truth.T_base_cam @ bump, ExtrinsicCheckConfig()
        )
    assert check.status == "mismatch"
    assert "recalibrate" in caplog.text


def test_self_check_without_floor_in_view_is_unobservable() -> None:
    scene_depth = np.zeros((48, 64), np.float32)
    frame = RGBDFrame(0, 0, np.zeros((48, 64, 3), np.uint8), scene_depth, d435_intrinsics(64, 48))
    check = check_extrinsic_against_floor(frame, np.eye(4), ExtrinsicCheckConfig())
    assert check.status == "unobservable"
