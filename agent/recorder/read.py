"""One recorded trial read back from its bag (and its rotated splits): what `owmm replay` re-decides from.

Only the streams a decision is made from are kept: the events, the camera frames with their
intrinsics, and the arm's current reports. Everything is in the agent's own types again (SI units,
integer-nanosecond stamps).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2 import Reader

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.errors import DataError
from agent.recorder import messages as m
from agent.safety import JointCurrents

_SPLIT = re.compile(r"^(?P<name>.+)\.(?P<k>\d+)$")


class Event(NamedTuple):
    """One `/owmm/events` message: its stamp, kind and JSON body (docs/recorder.md lists the kinds)."""

    stamp_ns: int
    kind: str
    body: Mapping[str, Any]


@dataclass(frozen=True, kw_only=True)
class RecordedTrial:
    """What one trial's bag holds for a replay. `frames` are keyed by stamp (the events name the frame
    they came from by its stamp); they are empty when the bag was recorded with `images = false`."""

    paths: tuple[Path, ...]
    custom: Mapping[str, str]
    events: tuple[Event, ...]
    currents: tuple[JointCurrents, ...]
    frames: Mapping[int, RGBDFrame] = field(default_factory=dict)

    def first(self, kind: str) -> Event | None:
        return next((e for e in self.events if e.kind == kind), None)

    def of_kind(self, *kinds: str) -> tuple[Event, ...]:
        return tuple(e for e in self.events if e.kind in kinds)

    @property
    def trial_index(self) -> int | None:
        text = self.custom.get("owmm.trial_index")
        return None if text is None else int(text)

    @property
    def thresholds_a(self) -> tuple[float, ...] | None:
        """The safety monitor's limits the run had, when the bag names them."""
        text = self.custom.get("owmm.current_thresholds_a")
        return None if text is None else tuple(float(v) for v in json.loads(text))


def bag_splits(path: Path) -> tuple[Path, ...]:
    """`path` and its rotated continuations `<path>.1`, `<path>.2`... in order (`path` may name any)."""
    match = _SPLIT.match(path.name)
    first = path
    if match and path.with_name(match.group("name")).is_dir():
        first = path.with_name(match.group("name"))
    splits = [first]
    while (nxt := first.with_name(f"{first.name}.{len(splits)}")).is_dir():
        splits.append(nxt)
    return tuple(splits)


def read_trial(path: Path) -> RecordedTrial:
    """The trial in the bag folder `path` (with its splits); `DataError` when it cannot be read."""
    paths = bag_splits(path)
    for p in paths:
        if not (p / "metadata.yaml").is_file():
            raise DataError(
                f"{p}: no metadata.yaml (not a bag, or not closed cleanly: recover it with `mcap recover`)"
            )
    custom: dict[str, str] = {}
    events: list[Event] = []
    currents: list[JointCurrents] = []
    images: dict[tuple[str, int], Any] = {}
    infos: dict[int, Any] = {}
    try:
        for p in paths:
            with Reader(p) as reader:
                custom.update(reader.storage.metadata.custom or {})
                for topic, msg in _messages(reader):
                    if topic == "/owmm/events":
                        events.append(Event(m.stamp_ns_of(msg.header), msg.kind, json.loads(msg.json)))
                    elif topic == "/arm/joint_states":
                        amps = tuple(float(a) for a in msg.effort)
                        currents.append(JointCurrents(m.stamp_ns_of(msg.header), amps))
                    elif topic in ("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw"):
                        images[topic, m.stamp_ns_of(msg.header)] = msg
                    elif topic == "/camera/color/camera_info":
                        infos[m.stamp_ns_of(msg.header)] = msg
    except DataError:
        raise
    except Exception as err:
        raise DataError(f"{path}: unreadable bag: {err}") from err
    frames = {
        t: _frame(t, images[rgb_key], images[depth_key], info)
        for t, info in infos.items()
        if (rgb_key := ("/camera/color/image_raw", t)) in images
        and (depth_key := ("/camera/aligned_depth_to_color/image_raw", t)) in images
    }
    return RecordedTrial(
        paths=paths,
        custom=custom,
        events=tuple(sorted(events, key=lambda e: e.stamp_ns)),
        currents=tuple(sorted(currents)),
        frames=frames,
    )


def _messages(reader: Reader) -> Iterator[tuple[str, Any]]:
    store = m.typestore()
    for connection, _, raw in reader.messages():
        yield connection.topic, store.deserialize_cdr(raw, connection.msgtype)


def _frame(stamp_ns: int, rgb: Any, depth: Any, info: Any) -> RGBDFrame:
    """The frame as the agent held it. Its `seq` is not in the image messages: the events that name a
    frame carry it, so here it is 0 (perception and the policy do not read it)."""
    k = info.k
    intrinsics = CameraIntrinsics(
        width=int(info.width),
        height=int(info.height),
        fx=float(k[0]),
        fy=float(k[4]),
        cx=float(k[2]),
        cy=float(k[5]),
        distortion=tuple(float(d) for d in info.d),
    )
    return RGBDFrame(
        stamp_ns=stamp_ns,
        seq=0,
        rgb=m.image_array(rgb).copy(),
        depth_m=m.image_array(depth).copy(),
        intrinsics=intrinsics,
    )
