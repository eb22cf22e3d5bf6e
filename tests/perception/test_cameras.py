"""The streaming camera's three reads and stall watchdog, the RealSense backend on a fake driver, and replay
from a frame folder and from a ROS 2 bag written here with rosbags."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pytest

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.camera.realsense import PyRealSenseDriver, RealSenseCamera, RealSenseConfig
from agent.camera.replay import (
    ReplayCamera,
    ReplayConfig,
    load_bag_frames,
    load_frame_folder,
    write_frame_folder,
)
from agent.camera.streaming import CapturedFrame, StallEvent, StreamConfig, StreamingCamera
from agent.clock import ManualClock
from agent.errors import DataError, DeviceConnectionError, DeviceTimeoutError, StaleDataError

pytestmark = pytest.mark.unit

K = CameraIntrinsics(width=8, height=6, fx=7.0, fy=7.0, cx=3.5, cy=2.5)
FAST = StreamConfig(grab_timeout_s=0.02, stall_timeout_s=1.0, watchdog_period_s=0.01, retry_delay_s=0.005)


def _frame(value: int) -> CapturedFrame:
    rgb = np.full((6, 8, 3), value, np.uint8)
    return CapturedFrame(rgb=rgb, depth_m=np.full((6, 8), 1.0 + value / 1000, np.float32), intrinsics=K)


class FakeDriver:
    """A RealSense pipeline stand-in: delivers frames on demand, or stalls (every wait times out)."""

    def __init__(self, config: RealSenseConfig) -> None:
        self.config = config
        self.starts = 0
        self.stops = 0
        self.stalled = False
        self.release = threading.Semaphore(0)  # one permit per frame the test lets through
        self.counter = 0

    def start(self) -> None:
        self.starts += 1
        self.stalled = False

    def stop(self) -> None:
        self.stops += 1

    def wait(self, timeout_s: float) -> CapturedFrame:
        if self.stalled or not self.release.acquire(timeout=timeout_s):
            raise DeviceTimeoutError("fake: no frame")
        self.counter += 1
        return _frame(self.counter)


def _camera(clock: ManualClock, on_stall: object = None) -> tuple[RealSenseCamera, FakeDriver]:
    drivers: list[FakeDriver] = []

    def factory(config: RealSenseConfig) -> FakeDriver:
        drivers.append(FakeDriver(config))
        return drivers[-1]

    camera = RealSenseCamera(
        RealSenseConfig(stream=FAST),
        clock=clock,
        on_stall=on_stall,
        driver_factory=factory,  # type: ignore[arg-type]
    )
    return camera, drivers[0]


def test_read_returns_a_frame_produced_after_the_call() -> None:
    clock = ManualClock(start_ns=10)
    camera, driver = _camera(clock)
    with camera:
        driver.release.release()
        first = camera.read(timeout_s=1.0)
        driver.release.release()
        second = camera.read(timeout_s=1.0)
    assert (first.seq, second.seq) == (1, 2)
    assert first.stamp_ns == 10
    assert isinstance(first, RGBDFrame)


def test_an_unexpected_error_in_a_grab_is_counted_and_capture_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    camera, driver = _camera(ManualClock())
    real_wait = driver.wait
    calls = iter([RuntimeError("backend bug")])

    def wait_failing_once(timeout_s: float) -> CapturedFrame:
        error = next(calls, None)
        if error is not None:
            raise error
        return real_wait(timeout_s)

    driver.wait = wait_failing_once  # type: ignore[method-assign]
    with camera:
        driver.release.release()
        frame = camera.read(timeout_s=5.0)
    assert frame.seq == 1
    assert camera.dropped_count == 1
    assert "unexpected error in a grab" in caplog.text


def test_async_read_times_out_when_no_fresh_frame_arrives() -> None:
    camera, driver = _camera(ManualClock())
    with camera:
        driver.release.release()
        camera.async_read(timeout_s=1.0)
        with pytest.raises(DeviceTimeoutError):
            camera.async_read(timeout_s=0.05)


def test_read_latest_raises_stale_data_when_the_frame_is_too_old() -> None:
    clock = ManualClock()
    camera, driver = _camera(clock)
    with camera:
        driver.release.release()
        frame = camera.read(timeout_s=1.0)
        assert camera.read_latest(max_age_s=0.1).seq == frame.seq
        clock.advance(0.2)
        with pytest.raises(StaleDataError):
            camera.read_latest(max_age_s=0.1)


def test_read_latest_before_any_frame_is_stale() -> None:
    camera, _ = _camera(ManualClock())
    with camera, pytest.raises(StaleDataError):
        camera.read_latest(max_age_s=10.0)


def test_watchdog_reports_a_stall_and_restarts_the_pipeline() -> None:
    clock = ManualClock()
    events: list[StallEvent] = []
    stalled = threading.Event()

    def on_stall(event: StallEvent) -> None:
        events.append(event)
        stalled.set()

    camera, driver = _camera(clock, on_stall)
    with camera:
        driver.release.release()
        camera.read(timeout_s=1.0)
        driver.stalled = True
        clock.advance(1.5)  # past stall_timeout_s with no frame
        assert stalled.wait(timeout=2.0)
        driver.release.release()
        after = camera.read(timeout_s=1.0)  # the restarted pipeline delivers again
    assert events[0].restarted
    assert events[0].silent_s >= 1.0
    assert driver.starts == 2
    assert camera.restart_count == 1
    assert after.seq == 2


def test_watchdog_is_quiet_while_frames_arrive() -> None:
    clock = ManualClock()
    camera, driver = _camera(clock)
    with camera:
        for _ in range(5):
            clock.advance(0.5)
            driver.release.release()
            camera.read(timeout_s=1.0)
    assert camera.stall_count == 0


def test_missing_pyrealsense2_is_a_clear_connection_error() -> None:
    with pytest.raises(DeviceConnectionError, match="pyrealsense2"):
        PyRealSenseDriver(RealSenseConfig()).start()


def test_realsense_config_rejects_a_mode_the_d435_lacks() -> None:
    with pytest.raises(ValueError, match="resolution"):
        RealSenseConfig(width=100, height=100)


def _recorded(count: int) -> list[RGBDFrame]:
    return [
        RGBDFrame(
            stamp_ns=1_000_000 * (i + 1), seq=i, rgb=_frame(i).rgb, depth_m=_frame(i).depth_m, intrinsics=K
        )
        for i in range(count)
    ]


def test_frame_folder_round_trips_colour_and_millimetre_depth(tmp_path: Path) -> None:
    frames = _recorded(3)
    write_frame_folder(tmp_path, frames)
    loaded = load_frame_folder(tmp_path)
    assert [f.stamp_ns for f in loaded] == [f.stamp_ns for f in frames]
    np.testing.assert_array_equal(loaded[2].rgb, frames[2].rgb)
    np.testing.assert_allclose(loaded[2].depth_m, frames[2].depth_m, atol=0.0005)
    assert loaded[0].intrinsics == K


def test_frame_folder_without_intrinsics_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError):
        load_frame_folder(tmp_path)


def test_replay_camera_plays_a_folder_in_order(tmp_path: Path) -> None:
    write_frame_folder(tmp_path, _recorded(3))
    camera = ReplayCamera(ReplayConfig(path=tmp_path, stream=FAST, rate=0.05), clock=ManualClock(start_ns=5))
    frames = []
    with camera:
        while not frames or int(frames[-1].rgb[0, 0, 0]) < 2:
            frames.append(camera.async_read(timeout_s=1.0))  # the one-slot buffer may skip a frame
    values = [int(f.rgb[0, 0, 0]) for f in frames]
    assert values == sorted(set(values))
    assert {f.stamp_ns for f in frames} == {5}  # restamped with the camera's clock


def _write_bag(path: Path, count: int, *, depth_encoding: str = "16UC1") -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]
    CameraInfo = ts.types["sensor_msgs/msg/CameraInfo"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    RegionOfInterest = ts.types["sensor_msgs/msg/RegionOfInterest"]

    def header(stamp_ns: int) -> object:
        return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="camera")

    with Writer(path, version=9) as writer:
        rgb_c = writer.add_connection("/camera/color/image_raw", Image.__msgtype__, typestore=ts)
        depth_c = writer.add_connection(
            "/camera/aligned_depth_to_color/image_raw", Image.__msgtype__, typestore=ts
        )
        info_c = writer.add_connection("/camera/color/camera_info", CameraInfo.__msgtype__, typestore=ts)
        info = CameraInfo(
            header=header(0),
            height=6,
            width=8,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=np.array([7.0, 0, 3.5, 0, 7.0, 2.5, 0, 0, 1]),
            r=np.eye(3).flatten(),
            p=np.zeros(12),
            binning_x=0,
            binning_y=0,
            roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        writer.write(info_c, 1, ts.serialize_cdr(info, CameraInfo.__msgtype__))
        for i in range(count):
            stamp = 10**9 + i * 33_000_000
            rgb = np.full((6, 8, 3), 10 * i, np.uint8)
            if depth_encoding == "16UC1":
                depth = np.full((6, 8), 1000 + i, np.uint16).tobytes()
                step = 16
            else:
                depth = np.full((6, 8), 1.0 + i / 1000, np.float32).tobytes()
                step = 32
            colour = Image(
                header=header(stamp),
                height=6,
                width=8,
                encoding="rgb8",
                is_bigendian=0,
                step=24,
                data=np.frombuffer(rgb.tobytes(), np.uint8),
            )
            depth_msg = Image(
                header=header(stamp + 1_000_000),
                height=6,
                width=8,
                encoding=depth_encoding,
                is_bigendian=0,
                step=step,
                data=np.frombuffer(depth, np.uint8),
            )
            writer.write(rgb_c, stamp, ts.serialize_cdr(colour, Image.__msgtype__))
            writer.write(depth_c, stamp + 1_000_000, ts.serialize_cdr(depth_msg, Image.__msgtype__))


@pytest.mark.parametrize("depth_encoding", ["16UC1", "32FC1"])
def test_bag_frames_pair_colour_with_aligned_depth(tmp_path: Path, depth_encoding: str) -> None:
    bag = tmp_path / "fixture"
    _write_bag(bag, 3, depth_encoding=depth_encoding)
    frames = load_bag_frames(
        bag,
        color_topic="/camera/color/image_raw",
        depth_topic="/camera/aligned_depth_to_color/image_raw",
        info_topic="/camera/color/camera_info",
    )
    assert len(frames) == 3
    assert frames[1].stamp_ns == 10**9 + 33_000_000
    assert int(frames[2].rgb[0, 0, 1]) == 20
    assert float(frames[2].depth_m[0, 0]) == pytest.approx(1.002, abs=1e-6)
    assert frames[0].intrinsics.fx == 7.0


def test_bag_without_the_depth_topic_is_a_data_error(tmp_path: Path) -> None:
    bag = tmp_path / "fixture"
    _write_bag(bag, 1)
    with pytest.raises(DataError, match="topics"):
        load_bag_frames(
            bag,
            color_topic="/camera/color/image_raw",
            depth_topic="/nope",
            info_topic="/camera/color/camera_info",
        )


def test_replay_camera_plays_a_bag(tmp_path: Path) -> None:
    bag = tmp_path / "fixture"
    _write_bag(bag, 2)
    # A manual clock: on the wall clock a 1 s hiccup of a loaded machine let the watchdog rewind the
    # replay, and the repeated frame broke the order check.
    camera = ReplayCamera(ReplayConfig(path=bag, stream=FAST, keep_stamps=True), clock=ManualClock())
    stamps: list[int] = []
    with camera:
        while not stamps or stamps[-1] < 10**9 + 33_000_000:
            stamps.append(camera.async_read(timeout_s=1.0).stamp_ns)
    assert set(stamps) <= {10**9, 10**9 + 33_000_000}
    assert stamps == sorted(set(stamps))


def test_a_failed_restart_is_reported_and_retried() -> None:
    clock = ManualClock()
    events: list[StallEvent] = []
    second = threading.Event()

    def on_stall(event: StallEvent) -> None:
        events.append(event)
        if len(events) == 2:
            second.set()

    camera, driver = _camera(clock, on_stall)
    with camera:
        real_start = driver.start
        attempts = []

        def flaky_start() -> None:
            attempts.append(1)
            if len(attempts) == 1:
                raise DeviceConnectionError("USB reset in progress")
            real_start()

        driver.start = flaky_start  # type: ignore[method-assign]
        driver.stalled = True
        clock.advance(1.5)
        while not second.is_set():  # each stall needs another silent stall_timeout_s
            clock.advance(0.5)
            second.wait(timeout=0.02)
    assert [e.restarted for e in events] == [False, True]
    assert "USB reset" in events[0].error


class WedgedCamera(StreamingCamera):
    """A backend whose `_grab` ignores its timeout and stop (a wedged driver) until `unwedge` is set."""

    def __init__(self, stream: StreamConfig) -> None:
        super().__init__(stream=stream, clock=ManualClock())
        self.grabbing = threading.Event()
        self.unwedge = threading.Event()

    def _start_stream(self) -> None:
        pass

    def _stop_stream(self) -> None:
        pass

    def _grab(self, timeout_s: float) -> CapturedFrame:
        self.grabbing.set()
        self.unwedge.wait()
        raise DeviceTimeoutError("wedged")


def test_close_gives_up_on_a_wedged_capture_thread_after_its_bound(caplog: pytest.LogCaptureFixture) -> None:
    camera = WedgedCamera(dataclasses.replace(FAST, join_timeout_s=0.05))
    camera.open()
    try:
        assert camera.grabbing.wait(timeout=5.0)
        camera.close()  # returns although the capture thread is still blocked in _grab
        assert "owmm-camera-capture did not stop" in caplog.text
        assert not camera.is_open
    finally:
        camera.unwedge.set()
    for thread in threading.enumerate():
        if thread.name.startswith("owmm-camera"):
            thread.join(timeout=5.0)


class HangingRestartCamera(StreamingCamera):
    """A backend that never delivers, and whose restart after a stall hangs until `unhang` is set."""

    def __init__(self, stream: StreamConfig, clock: ManualClock) -> None:
        super().__init__(stream=stream, clock=clock)
        self.starts = 0
        self.restarting = threading.Event()
        self.unhang = threading.Event()

    def _start_stream(self) -> None:
        self.starts += 1
        if self.starts > 1:
            self.restarting.set()
            self.unhang.wait()

    def _stop_stream(self) -> None:
        pass

    def _grab(self, timeout_s: float) -> CapturedFrame:
        self._stop.wait(timeout_s)
        raise DeviceTimeoutError("no frame")


def test_close_does_not_wait_for_ever_on_a_hanging_restart(caplog: pytest.LogCaptureFixture) -> None:
    clock = ManualClock()
    camera = HangingRestartCamera(dataclasses.replace(FAST, join_timeout_s=0.05), clock)
    camera.open()
    try:
        clock.advance(1.5)  # a stall: the watchdog restarts the stream, and the restart hangs
        assert camera.restarting.wait(timeout=5.0)
        camera.close()
        assert "restart still runs" in caplog.text
    finally:
        camera.unhang.set()
    for thread in threading.enumerate():
        if thread.name.startswith("owmm-camera"):
            thread.join(timeout=5.0)


def test_stream_config_refuses_a_join_bound_shorter_than_a_grab() -> None:
    with pytest.raises(ValueError, match="join_timeout_s"):
        StreamConfig(grab_timeout_s=1.0, join_timeout_s=0.5)
