"""Pose sources: mode selection, the T265 projection and its missing-library error, and replay files."""

from __future__ import annotations

import builtins
import math
from pathlib import Path

import pytest

from agent.clock import ManualClock
from agent.config import from_mapping
from agent.errors import DataError, DeviceConnectionError, DeviceTimeoutError, StaleDataError
from agent.odometry.config import OdometryConfig
from agent.odometry.interface import VisualOdometrySample
from agent.odometry.modes import MotionMode, mode_for_twist, realisable_twist
from agent.odometry.replay import RecordingPoseSource, ReplayPoseSource, read_samples, write_samples
from agent.odometry.t265 import T265Config, T265PoseSource, t265_to_planar
from agent.types import BodyTwist, Pose2D

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    ("twist", "mode"),
    [
        (BodyTwist(0.0, 0.0, 0.0), MotionMode.STOPPED),
        (BodyTwist(0.1, 0.05, 0.3), MotionMode.PARALLEL),  # vy ≠ 0 wins, wz dropped
        (BodyTwist(0.3, 0.0, 0.0), MotionMode.ACKERMANN),
        (BodyTwist(0.1, 0.0, 0.5), MotionMode.SPIN),  # R = 0.2 m < 0.4764 m
        (BodyTwist(0.5, 0.0, 0.5), MotionMode.ACKERMANN),  # R = 1 m
        (BodyTwist(0.0, 0.0, -0.5), MotionMode.SPIN),
    ],
)
def test_mode_for_twist_follows_the_ranger_driver(twist: BodyTwist, mode: MotionMode) -> None:
    assert mode_for_twist(twist) is mode


def test_spin_drives_no_translation() -> None:
    assert realisable_twist(BodyTwist(0.1, 0.0, 0.5)) == BodyTwist(0.0, 0.0, 0.5)


def test_t265_pure_yaw_maps_to_planar_heading() -> None:
    angle = 0.7  # about +y (up): a left turn
    q = (0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2))
    pose, _ = t265_to_planar((0.0, 0.0, -1.0), q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0))
    assert pose == pytest.approx(Pose2D(1.0, 0.0, angle))  # -z is forward


def test_t265_offset_camera_reports_the_base_origin_and_body_twist() -> None:
    # the base spins in place at 1 rad/s at the origin, turned left by 90 deg; the T265 sits 30 cm
    # ahead of its centre, so the camera is at planar (0, 0.3) moving at (-0.3, 0)
    q = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))
    pose, twist = t265_to_planar(
        (-0.3, 0.0, 0.0),  # T265 axes: planar x = -z, y = -x
        q,
        (0.0, 0.0, 0.3),
        (0.0, 1.0, 0.0),
        Pose2D(0.3, 0.0, 0.0),
    )
    assert tuple(pose) == pytest.approx((0.0, 0.0, math.pi / 2))
    assert tuple(twist) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)


def test_t265_without_pyrealsense2_is_a_connection_error_naming_the_build(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real_import = builtins.__import__

    def no_realsense(name: str, *args: object, **kwargs: object) -> object:
        if name == "pyrealsense2":
            raise ImportError("No module named 'pyrealsense2'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_realsense)
    source = T265PoseSource(T265Config(), ManualClock())
    with pytest.raises(DeviceConnectionError, match=r"v2\.53\.1"):
        source.open()
    assert not source.is_open


def _recording() -> list[VisualOdometrySample]:
    return [
        VisualOdometrySample(1_000_000_000, Pose2D(0.0, 0.0, 0.0), BodyTwist(0.1, 0.0, 0.0), 3),
        VisualOdometrySample(1_100_000_000, Pose2D(0.01, 0.0, 0.0), None, 2),
        VisualOdometrySample(1_200_000_000, Pose2D(0.02, 0.001, 0.01), BodyTwist(0.1, 0.0, 0.1), 3),
    ]


def test_recording_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "vo.jsonl"
    write_samples(path, _recording())
    assert read_samples(path) == _recording()


def test_malformed_recording_line_is_a_data_error_naming_the_line(tmp_path: Path) -> None:
    path = tmp_path / "vo.jsonl"
    write_samples(path, _recording())
    path.write_text(path.read_text() + '{"stamp_ns": 2000000000, "x": 0.0}\n')
    with pytest.raises(DataError, match=r"vo\.jsonl:4"):
        read_samples(path)


def test_replay_plays_samples_against_the_clock(tmp_path: Path) -> None:
    path = tmp_path / "vo.jsonl"
    write_samples(path, _recording())
    clock = ManualClock(start_ns=5_000_000_000)
    with ReplayPoseSource(path, clock) as source:
        assert source.latest().pose == Pose2D(0.0, 0.0, 0.0)
        clock.advance(0.15)
        sample = source.latest()
        assert sample.pose == Pose2D(0.01, 0.0, 0.0)
        assert sample.stamp_ns == 5_100_000_000  # re-stamped onto the clock
        clock.advance(1.0)
        with pytest.raises(StaleDataError):
            source.latest(max_age_s=0.5)


def test_replay_before_the_first_sample_is_a_timeout(tmp_path: Path) -> None:
    path = tmp_path / "vo.jsonl"
    write_samples(path, [])
    with ReplayPoseSource(path, ManualClock()) as source, pytest.raises(DeviceTimeoutError):
        source.latest()


def test_recording_source_writes_what_it_handed_out(tmp_path: Path) -> None:
    source_path, recorded_path = tmp_path / "in.jsonl", tmp_path / "out.jsonl"
    write_samples(source_path, _recording())
    clock = ManualClock(start_ns=1_000_000_000)
    with RecordingPoseSource(ReplayPoseSource(source_path, clock), recorded_path) as recorder:
        for _ in range(3):
            recorder.latest()
            recorder.latest()  # a repeat is not recorded twice
            clock.advance(0.1)
    assert [s.pose for s in read_samples(recorded_path)] == [s.pose for s in _recording()]


def test_odometry_config_loads_nested_tables() -> None:
    config = from_mapping(OdometryConfig, {"fusion": {"vo_timeout_s": 0.8}, "t265": {"camera_x": 0.25}})
    assert config.fusion.vo_timeout_s == 0.8
    assert config.t265.camera_in_base == Pose2D(0.25, 0.0, 0.0)
