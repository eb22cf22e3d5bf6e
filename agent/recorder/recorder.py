"""`FlightRecorder`: the tap that writes each trial into its own bag, on a thread of its own.

Taps are called from driver threads, so each call only converts nothing and enqueues (stamp, topic,
value); the writer thread builds the ROS message, serialises and writes. A full queue drops the
message and counts it. Nothing the recorder does raises into a trial: a failure is logged and counted
(`stats`), and the trial goes on without (the rest of) its bag.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import queue
import re
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.lifecycle import Lifecycle
from agent.recorder import messages as m
from agent.recorder.bag import RecorderError, RotatingBag
from agent.recorder.config import RecorderConfig
from agent.recorder.topics import TOPICS
from agent.taps import ArmCommandKind, CanDirection, Tap

if TYPE_CHECKING:
    from agent.base.interface import WheelOdometry
    from agent.camera.interface import RGBDFrame
    from agent.odometry.ekf import PoseEstimate
    from agent.odometry.interface import VisualOdometrySample
    from agent.safety import JointCurrents
    from agent.trials.record import TrialRecord
    from agent.types import BodyTwist, Twist3D

log = logging.getLogger(__name__)

_BAG_NAME = re.compile(r"^.+-trial-\d{6}(\.\d+)?$")
_CLOSE_TIMEOUT_S = 60.0  # a trial waits at most this long for its bag to be written out


@dataclass
class RecorderStats:
    """Counts since open: what was written, dropped (queue full), left out (no bag open) or failed."""

    written: int = 0
    dropped: int = 0
    unrecorded: int = 0
    errors: int = 0
    bags_deleted: int = 0


@dataclass(frozen=True)
class _Open:
    path: Path
    custom_data: dict[str, str]
    stamp_ns: int


@dataclass(frozen=True)
class _Close:
    done: threading.Event
    result: list[Path]


@dataclass(frozen=True)
class _Flush:
    done: threading.Event


_Message = tuple[int, str, Callable[[], Any]]  # stamp, topic, builder of the ROS message


class FlightRecorder(Tap, Lifecycle):
    """Records every trial the robot runs into `<folder>/<run_id>-trial-<index>` (folder default: the
    run's `bags/`). `static_transforms` (calibrated frames) open every bag on `/tf_static`."""

    def __init__(
        self, config: RecorderConfig, *, static_transforms: tuple[m.StaticTransform, ...] = ()
    ) -> None:
        self.config = config
        self.static_transforms = static_transforms
        self.stats = RecorderStats()
        self._queue: queue.Queue[_Message | _Open | _Close | _Flush | None] = queue.Queue(
            config.queue_messages
        )
        self._thread: threading.Thread | None = None
        self._bag: RotatingBag | None = None
        self._recording = False  # a trial's bag is open (set by the caller's thread, read by taps)
        self._last_frame_seq = -1
        self._last_wheel_ns = -1
        self._last_vo_ns = -1
        self._kernel_stream: dict[int, bytes] = {}  # the content last recorded per id (tx thread only)
        self._run_dir: Path | None = None
        self._thresholds_a: tuple[float, ...] | None = None

    # ---- lifecycle

    def _open(self) -> None:
        m.typestore()  # parse the definitions now, not on a driver's first sample
        self._thread = threading.Thread(target=self._run, name="owmm-recorder", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        if self._recording:
            self._finish(reason="recorder closed")
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join(_CLOSE_TIMEOUT_S)
            self._thread = None

    # ---- the loop's calls

    def safety_limits(self, thresholds_a: tuple[float, ...]) -> None:
        self._thresholds_a = tuple(thresholds_a)

    def trial_started(self, *, run_dir: Path, run_id: str, trial_index: int, stamp_ns: int) -> None:
        self._require_open()
        if self._recording:
            self._finish(reason="a new trial started")
        folder = self.config.folder or run_dir / "bags"
        self._run_dir = run_dir
        custom = {
            "owmm.run_id": run_id,
            "owmm.trial_index": str(trial_index),
            "owmm.clock_ns_at_start": str(stamp_ns),
            "owmm.wall_time_ns_at_start": str(time.time_ns()),
            "owmm.run_dir": str(run_dir),  # where `owmm replay` finds the trial record and checkpoints
        }
        if self._thresholds_a is not None:  # what `owmm replay` re-runs the safety monitor with
            custom["owmm.current_thresholds_a"] = json.dumps(list(self._thresholds_a))
        self._last_frame_seq = self._last_wheel_ns = self._last_vo_ns = -1
        self._kernel_stream = {}  # every bag starts with the stream's content
        self._queue.put(_Open(folder / f"{run_id}-trial-{trial_index:06d}", custom, stamp_ns))
        self._recording = True
        self.event(stamp_ns, "trial_started", {"run_id": run_id, "trial_index": trial_index})

    def trial_ended(self, record: TrialRecord) -> tuple[str, ...]:
        if not self._recording:
            return ()
        end = record.ended_ns
        # Every trip within the bag's time, the close's too: `owmm replay` re-runs the monitor on all of
        # the bag's currents, so a trip it finds must be a recorded one.
        close_trips = record.close.safety_events if record.close is not None else ()
        for e in (*record.safety_events, *close_trips):
            self.event(e.stamp_ns, "safety_trip", e._asdict())
        if record.action is not None:
            self.event(end, "action", dataclasses.asdict(record.action))
        if record.close is not None:
            self.event(end, "close", dataclasses.asdict(record.close))
        if record.failure is not None:  # a trial the loop could not run: no action, why instead
            self.event(end, "trial_failed", dataclasses.asdict(record.failure))
        self.event(
            end,
            "reward",
            {"value": record.reward, "source": record.reward_source, "reason": record.reward_reason},
        )
        self.event(
            end, "phases", {"timings_s": [list(t) for t in record.timings], "notes": list(record.notes)}
        )
        self.event(end, "trial_ended", {"trial_index": record.trial_index, "started_ns": record.started_ns})
        return tuple(self._reference(p) for p in self._finish(reason=""))

    def trial_aborted(self, stamp_ns: int, reason: str) -> None:
        if self._recording:
            self.event(stamp_ns, "trial_aborted", {"reason": reason})
            self._finish(reason=reason)

    def flush(self, timeout_s: float = _CLOSE_TIMEOUT_S) -> bool:
        """Wait until everything enqueued so far is in the file (a sync point); False on timeout."""
        done = threading.Event()
        self._queue.put(_Flush(done))
        return done.wait(timeout_s)

    def _finish(self, *, reason: str) -> list[Path]:
        self._recording = False
        close = _Close(threading.Event(), [])
        self._queue.put(close)
        if not close.done.wait(_CLOSE_TIMEOUT_S):
            self.stats.errors += 1
            log.error("the recorder did not close its bag within %.0f s (%s)", _CLOSE_TIMEOUT_S, reason)
        return close.result

    def _reference(self, path: Path) -> str:
        """The bag as the trial record names it: relative to the run folder when inside it."""
        if self._run_dir is not None and path.is_relative_to(self._run_dir):
            return path.relative_to(self._run_dir).as_posix()
        return str(path)

    # ---- the streams (called from any thread: enqueue only)

    def _put(self, stamp_ns: int, topic: str, build: Callable[[], Any]) -> None:
        if not self._recording:
            self.stats.unrecorded += 1
            return
        try:
            self._queue.put_nowait((stamp_ns, topic, build))
        except queue.Full:
            self.stats.dropped += 1

    def camera_frame(self, frame: RGBDFrame) -> None:
        if frame.seq == self._last_frame_seq:  # read_latest hands the same frame out again
            return
        self._last_frame_seq = frame.seq
        t, intr = frame.stamp_ns, frame.intrinsics
        if self.config.images:
            self._put(t, "/camera/color/image_raw", lambda: m.image(t, "camera_color", frame.rgb, "rgb8"))
            self._put(
                t,
                "/camera/aligned_depth_to_color/image_raw",
                lambda: m.image(t, "camera_color", frame.depth_m, "32FC1"),
            )
        self._put(
            t,
            "/camera/color/camera_info",
            lambda: m.camera_info(
                t,
                "camera_color",
                width=intr.width,
                height=intr.height,
                fx=intr.fx,
                fy=intr.fy,
                cx=intr.cx,
                cy=intr.cy,
                distortion=intr.distortion,
            ),
        )

    def visual_odometry(self, sample: VisualOdometrySample) -> None:
        if sample.stamp_ns <= self._last_vo_ns:
            return
        self._last_vo_ns = t = sample.stamp_ns
        p, v = sample.pose, sample.twist
        self._put(
            t,
            "/t265/odom",
            lambda: m.odometry(
                t,
                "t265_odom",
                "t265_pose",
                x=p.x,
                y=p.y,
                yaw=p.yaw,
                vx=v.vx if v else float("nan"),
                vy=v.vy if v else float("nan"),
                wz=v.wz if v else float("nan"),
            ),
        )
        self._put(t, "/t265/confidence", lambda: m.uint8(sample.confidence))

    def wheel_odometry(self, odom: WheelOdometry) -> None:
        if odom.stamp_ns <= self._last_wheel_ns:
            return
        self._last_wheel_ns = t = odom.stamp_ns
        p, v = odom.pose, odom.twist
        self._put(
            t,
            "/odom/wheel",
            lambda: m.odometry(t, "odom", "base_link", x=p.x, y=p.y, yaw=p.yaw, vx=v.vx, vy=v.vy, wz=v.wz),
        )

    def fused_estimate(self, estimate: PoseEstimate) -> None:
        t, p, v, cov = estimate.stamp_ns, estimate.pose, estimate.twist, estimate.covariance.copy()
        self._put(
            t,
            "/odom/fused",
            lambda: m.odometry(
                t,
                "odom",
                "base_link",
                x=p.x,
                y=p.y,
                yaw=p.yaw,
                vx=v.vx,
                vy=v.vy,
                wz=v.wz,
                pose_covariance_xy_yaw=cov,
            ),
        )

    def joint_currents(self, sample: JointCurrents) -> None:
        self._put(sample.stamp_ns, "/arm/joint_states", lambda: m.joint_state(sample.stamp_ns, sample.amps))

    def base_command(self, stamp_ns: int, twist: BodyTwist) -> None:
        self._put(
            stamp_ns,
            "/base/cmd_vel",
            lambda: m.twist_stamped(stamp_ns, "base_link", twist.vx, twist.vy, twist.wz),
        )

    def arm_command(
        self,
        stamp_ns: int,
        kind: ArmCommandKind,
        *,
        twist: Twist3D | None = None,
        frame: str = "",
        duration_s: float = 0.0,
        opening: float = float("nan"),
    ) -> None:
        tw = twist or (0.0,) * 6
        self._put(
            stamp_ns,
            "/arm/command",
            lambda: m.arm_command(
                stamp_ns,
                kind,
                frame=frame,
                linear=(tw[0], tw[1], tw[2]),
                angular=(tw[3], tw[4], tw[5]),
                duration_s=duration_s,
                opening=opening,
            ),
        )

    def can_frame(
        self, stamp_ns: int, can_id: int, data: bytes, *, direction: CanDirection, is_extended: bool = False
    ) -> None:
        payload = bytes(data)
        self._put(
            stamp_ns,
            "/can/frames",
            lambda: m.can_frame(stamp_ns, can_id, payload, is_tx=direction == "tx", is_extended=is_extended),
        )

    def kernel_stream_frame(self, stamp_ns: int, can_id: int, data: bytes) -> None:
        # Refreshed every period with mostly the same content: a change is what the bus will carry.
        if not self._recording:
            return
        payload = bytes(data)
        if self._kernel_stream.get(can_id) == payload:
            return
        self._kernel_stream[can_id] = payload
        self._put(
            stamp_ns,
            "/can/frames",
            lambda: m.can_frame(stamp_ns, can_id, payload, is_tx=True, is_extended=False, frame_id="can_bcm"),
        )

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        body = dict(payload)
        self._put(stamp_ns, "/owmm/events", lambda: m.event(stamp_ns, kind, body))

    # ---- the writer thread

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=self.config.max_chunk_age_s)
            except queue.Empty:
                bag = self._bag
                if bag is not None:  # a quiet stream still reaches the file within max_chunk_age_s
                    self._guard("flush", functools.partial(bag.flush_if_old, self.config.max_chunk_age_s))
                continue
            if item is None:
                self._close_bag()
                return
            if isinstance(item, _Open):
                self._close_bag()
                self._open_bag(item)
            elif isinstance(item, _Close):
                closed = self._close_bag()
                item.result.extend(closed)
                item.done.set()
                self._enforce_budget(keep=set(closed))
            elif isinstance(item, _Flush):
                self._guard("flush", lambda: self._bag.flush() if self._bag else None)
                item.done.set()
            else:
                self._write(item)

    def _write(self, item: _Message) -> None:
        bag = self._bag
        if bag is None:
            self.stats.unrecorded += 1
            return
        stamp_ns, topic, build = item
        if self._guard(topic, lambda: bag.write(topic, TOPICS[topic], stamp_ns, build())):
            self.stats.written += 1

    def _guard(self, what: str, step: Callable[[], object]) -> bool:
        try:
            step()
        except Exception:
            self.stats.errors += 1
            if self.stats.errors <= 10:  # the first few in full; a full disk would log every message
                log.exception("recorder: %s failed (the trial goes on)", what)
            return False
        return True

    def _open_bag(self, item: _Open) -> None:
        bag = RotatingBag(
            item.path,
            max_bag_bytes=self.config.max_bag_bytes,
            chunk_bytes=self.config.chunk_bytes,
            max_chunk_age_s=self.config.max_chunk_age_s,
            custom_data=item.custom_data,
        )
        try:
            item.path.parent.mkdir(parents=True, exist_ok=True)
            bag.open()
        except (OSError, RecorderError):
            self.stats.errors += 1
            log.exception("recorder: cannot open %s; this trial is not recorded", item.path)
            return
        self._bag = bag
        if self.static_transforms:
            tf = m.tf_message(item.stamp_ns, self.static_transforms)
            if self._guard(
                "/tf_static", lambda: bag.write("/tf_static", TOPICS["/tf_static"], item.stamp_ns, tf)
            ):
                self.stats.written += 1

    def _close_bag(self) -> list[Path]:
        bag, self._bag = self._bag, None
        if bag is None:
            return []
        self._guard("close", bag.close)
        return list(bag.paths)

    def _enforce_budget(self, *, keep: set[Path]) -> None:
        """Delete the oldest bags in the folder until they fit `max_total_bytes`; never one in `keep`
        (every split of the trial just recorded)."""
        folder = self.config.folder or (self._run_dir / "bags" if self._run_dir else None)
        if folder is None or not folder.is_dir():
            return
        bags = sorted(
            (p for p in folder.iterdir() if p.is_dir() and _BAG_NAME.match(p.name)),
            key=lambda p: p.stat().st_mtime_ns,
        )
        sizes = {p: sum(f.stat().st_size for f in p.iterdir() if f.is_file()) for p in bags}
        total = sum(sizes.values())
        for path in bags:
            if total <= self.config.max_total_bytes:
                break
            if path in keep:
                continue
            log.warning(
                "recorder: deleting %s (bags over the %d B budget)", path, self.config.max_total_bytes
            )
            if self._guard("delete", functools.partial(shutil.rmtree, path)):
                total -= sizes[path]
                self.stats.bags_deleted += 1
