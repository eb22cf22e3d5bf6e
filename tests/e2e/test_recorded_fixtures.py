"""The committed sensor fixtures: small, playable by the replay backends, and what their tools make."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agent.camera.replay import ReplayCamera, ReplayConfig, load_bag_frames
from agent.clock import ManualClock
from agent.odometry.replay import ReplayPoseSource, read_samples
from harness.fixtures import door_bag, t265_replay

pytestmark = pytest.mark.unit

FIXTURES = Path(door_bag.__file__).resolve().parent
BAG = FIXTURES / "door_d435"
VO = FIXTURES / "t265_standstill.jsonl"


def _bag_frames(path: Path) -> list:  # type: ignore[type-arg]
    return load_bag_frames(
        path,
        color_topic=door_bag.COLOR_TOPIC,
        depth_topic=door_bag.DEPTH_TOPIC,
        info_topic=door_bag.INFO_TOPIC,
    )


def test_the_committed_sensor_fixtures_stay_under_two_megabytes_and_all_fixtures_under_20_mib() -> None:
    # The recorded sessions (harness/fixtures/recorded, tests/replay) are the bulk; issue 23's budget
    # is 20 MiB for every fixture together.
    files = [p for p in FIXTURES.rglob("*") if p.is_file() and "__pycache__" not in p.parts]
    sensors = [p for p in files if "recorded" not in p.relative_to(FIXTURES).parts]
    assert sum(p.stat().st_size for p in sensors) < 2_000_000
    assert sum(p.stat().st_size for p in files) < 20 * 2**20


def test_the_committed_bag_holds_four_d435_like_frames_of_the_door() -> None:
    frames = _bag_frames(BAG)
    assert len(frames) == 4
    for frame in frames:
        assert frame.rgb.shape == (180, 320, 3)
        assert frame.intrinsics.fx == pytest.approx(227.5)
        assert 1.5 < float(np.median(frame.depth_m)) < 1.65
        assert 0.0 < float(np.mean(frame.depth_m == 0.0)) < 0.05  # a few dropouts, like a real sensor


def test_the_committed_bag_is_what_the_tool_makes(tmp_path: Path) -> None:
    remade = _bag_frames(door_bag.write_bag(tmp_path / "bag"))
    committed = _bag_frames(BAG)
    assert len(remade) == len(committed)
    for a, b in zip(remade, committed, strict=True):
        assert a.stamp_ns == b.stamp_ns
        assert np.array_equal(a.rgb, b.rgb)
        assert np.array_equal(a.depth_m, b.depth_m)


def test_the_handle_stands_off_the_door_in_depth() -> None:
    # Without dropouts every pixel of the handle and the leaf has a depth, so none can read as "no depth".
    scene = dataclasses.replace(door_bag.DoorScene(), dropout=0.0)
    _, depth_mm = door_bag.render(scene, 0.0, np.random.default_rng(0))
    x = float(np.mean(scene.handle_x))
    # A point's pixel: u = fx * x / z + cx, v = fy * y / z + cy. The handle's centre at z = wall - standoff,
    # and the leaf 5 cm below the handle at z = wall.
    z_handle = scene.wall_z - scene.handle_standoff
    u = round(scene.fx * x / z_handle + scene.cx)
    v = round(scene.fy * float(np.mean(scene.handle_y)) / z_handle + scene.cy)
    u_leaf = round(scene.fx * x / scene.wall_z + scene.cx)
    v_leaf = round(scene.fy * (scene.handle_y[1] + 0.05) / scene.wall_z + scene.cy)
    assert abs(int(depth_mm[v, u]) - z_handle * 1000) < 10
    assert abs(int(depth_mm[v_leaf, u_leaf]) - scene.wall_z * 1000) < 10


def test_the_replay_camera_plays_the_bag_in_a_loop() -> None:
    with ReplayCamera(ReplayConfig(path=BAG, loop=True, rate=4.0)) as camera:
        frames = [camera.async_read(timeout_s=5.0) for _ in range(6)]
    assert [f.seq for f in frames] == sorted({f.seq for f in frames})


def test_the_vo_fixture_replays_a_base_at_rest() -> None:
    samples = read_samples(VO)
    assert len(samples) == 600
    clock = ManualClock(start_ns=5_000_000_000)
    with ReplayPoseSource(VO, clock) as source:
        clock.advance(10.0)
        sample = source.latest(max_age_s=0.1)
    assert sample.confidence == 3
    assert abs(sample.pose.x) < 0.01


def test_the_vo_fixture_is_what_the_tool_makes() -> None:
    assert read_samples(VO) == t265_replay.standstill_samples()
