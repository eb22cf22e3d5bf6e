"""The grasp perceiver end to end: a replayed rendered frame, a model server that is down, the fallback."""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.camera.replay import ReplayCamera, ReplayConfig, write_frame_folder
from agent.camera.streaming import StreamConfig
from agent.perception.calibration_files import CameraCalibration
from agent.perception.geometry import PerceptionError, angle_between
from agent.perception.grasp import perceive_grasp
from agent.perception.model_server import ModelServerConfig
from agent.perception.segmentation import GroundTruthSegmenter
from agent.perception.service import (
    FallbackSegmenter,
    GraspPerceptionConfig,
    SegmentationConfig,
    build_segmenter,
    with_calibrated_intrinsics,
)
from tests.perception.scenes import render_scene

pytestmark = pytest.mark.sim


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_chain_falls_back_to_depth_planes_when_the_server_is_down(tmp_path: Path) -> None:
    scene = render_scene("B", distance_m=0.9, angle_rad=math.radians(15), seed=21)
    write_frame_folder(tmp_path, [scene.frame])
    calibration = CameraCalibration(intrinsics=scene.frame.intrinsics, T_base_cam=scene.truth.T_base_cam)
    config = GraspPerceptionConfig(
        segmentation=SegmentationConfig(
            model_server=ModelServerConfig(url=f"http://127.0.0.1:{_free_port()}")
        )
    )
    camera = ReplayCamera(ReplayConfig(path=tmp_path, loop=True, stream=StreamConfig(grab_timeout_s=0.05)))
    with camera, build_segmenter(config.segmentation, calibration) as segmenter:
        frame = with_calibrated_intrinsics(camera.async_read(2.0), calibration)
        result = perceive_grasp(frame, segmenter.segment(frame), calibration.T_base_cam, config.geometry)
    assert math.degrees(angle_between(result.n_base, scene.truth.n_base_door)) < 3.0
    assert np.linalg.norm(result.p_base - scene.truth.p_base_handle) < 0.02
    assert result.target.source == "perception"


def test_fallback_chain_reports_every_failure() -> None:
    scene = render_scene("A", distance_m=1.0, angle_rad=0.0, seed=2)
    empty = GroundTruthSegmenter(
        lambda frame: np.zeros((480, 640), np.int32), door_labels={1}, handle_labels={2}
    )
    also_empty = GroundTruthSegmenter(
        lambda frame: np.zeros((480, 640), np.int32), door_labels={1}, handle_labels={2}
    )
    with (
        FallbackSegmenter([empty, also_empty]) as chain,
        pytest.raises(PerceptionError, match="every segmenter"),
    ):
        chain.segment(scene.frame)


@pytest.mark.unit
def test_perception_config_loads_from_a_toml_table() -> None:
    from agent.config.loader import from_mapping

    config = from_mapping(
        GraspPerceptionConfig,
        {"segmentation": {"backend": "depth_plane"}, "geometry": {"standoff_m": 0.8}},
        key="perception",
    )
    assert config.segmentation.backend == "depth_plane"
    assert config.geometry.standoff_m == 0.8


@pytest.mark.unit
def test_perception_config_names_a_bad_key() -> None:
    from agent.config.loader import from_mapping
    from agent.errors import ConfigError

    with pytest.raises(ConfigError, match="standoff_m"):
        from_mapping(GraspPerceptionConfig, {"geometry": {"standoff_m": -1.0}}, key="perception")


def _frame_with(intrinsics: CameraIntrinsics) -> RGBDFrame:
    size = (intrinsics.height, intrinsics.width)
    return RGBDFrame(
        stamp_ns=1,
        seq=1,
        rgb=np.zeros((*size, 3), np.uint8),
        depth_m=np.ones(size, np.float32),
        intrinsics=intrinsics,
    )


@pytest.mark.unit
def test_calibrated_intrinsics_replace_the_cameras_own() -> None:
    factory = CameraIntrinsics(width=128, height=128, fx=93.1, fy=93.1, cx=64.0, cy=64.0)
    calibrated = CameraIntrinsics(width=128, height=128, fx=93.1, fy=93.1, cx=64.0, cy=63.0)
    calibration = CameraCalibration(intrinsics=calibrated, T_base_cam=np.eye(4))
    assert with_calibrated_intrinsics(_frame_with(factory), calibration).intrinsics == calibrated


@pytest.mark.unit
def test_calibration_for_another_image_size_is_refused() -> None:
    camera = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=320.0, cy=240.0)
    other = CameraIntrinsics(width=128, height=128, fx=93.1, fy=93.1, cx=64.0, cy=63.0)
    calibration = CameraCalibration(intrinsics=other, T_base_cam=np.eye(4))
    with pytest.raises(PerceptionError, match="calibration is for 128 x 128"):
        with_calibrated_intrinsics(_frame_with(camera), calibration)
