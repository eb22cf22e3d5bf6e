"""One picture of a recorded trial, drawn from its bag alone (docs/recorder.md, "Opening a bag"):

    python -m harness.bag_view BAG --out trial.png

What a bag viewer's layout shows: I_s with the grasp target projected through the recorded camera
calibration (`/tf_static`, `/camera/color/camera_info`), I_f, the arm's joint currents against the
bag's safety thresholds, the base's commanded and measured velocity, the trial's events on the time
axis, and the topic table that `ros2 bag info` prints. Reads with rosbags only, so it needs no ROS.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.rosbag2 import Reader

from agent.perception.geometry import quaternion_to_rotation
from agent.recorder import messages as m
from agent.recorder.read import RecordedTrial, bag_splits, read_trial


@dataclass(frozen=True)
class BagView:
    """What the picture drew, for a caller (or a test) to check against the bag."""

    topics: dict[str, tuple[str, int]]  # topic -> (message type, count), every split
    current_samples: int
    base_commands: int
    events: tuple[str, ...]
    target_px: tuple[float, float] | None  # where the first grasp target lies in I_s


def _series(bag: Path) -> tuple[dict[str, tuple[str, int]], dict[str, list[Any]]]:
    """The topic table (from the bags' own message counts) and the few streams the picture plots, as
    (stamp_ns, message) lists; only those streams' messages are read (`read_trial` has the rest)."""
    counts: Counter[str] = Counter()
    types: dict[str, str] = {}
    wanted = {"/base/cmd_vel", "/odom/wheel", "/tf_static"}
    series: dict[str, list[Any]] = {t: [] for t in wanted}
    store = m.typestore()
    for split in bag_splits(bag):
        with Reader(split) as reader:
            for connection in reader.connections:
                types[connection.topic] = connection.msgtype
                counts[connection.topic] += connection.msgcount
            plotted = [c for c in reader.connections if c.topic in wanted]
            # No connections would mean every message to rosbags: a bag without these topics reads none.
            for connection, stamp_ns, raw in reader.messages(connections=plotted) if plotted else ():
                series[connection.topic].append((stamp_ns, store.deserialize_cdr(raw, connection.msgtype)))
    return {t: (types[t], counts[t]) for t in sorted(types)}, series


def _camera_from_base(tf_static: list[Any]) -> npt.NDArray[np.float64] | None:
    """T_cam_base from the bag's calibrated base_link -> camera transform, or None without one."""
    for _, msg in tf_static:
        for t in msg.transforms:
            if t.header.frame_id == "base_link":
                q, p = t.transform.rotation, t.transform.translation
                T = np.eye(4)
                T[:3, :3] = quaternion_to_rotation((q.x, q.y, q.z, q.w))
                T[:3, 3] = (p.x, p.y, p.z)
                return np.asarray(np.linalg.inv(T), dtype=np.float64)
    return None


def _target_pixel(trial: RecordedTrial, tf_static: list[Any]) -> tuple[int, tuple[float, float]] | None:
    """(frame stamp, pixel) of the first grasp target: p_cam = T_cam_base p_base, u = fx x / z + cx."""
    event = trial.first("grasp_target")
    T = _camera_from_base(tf_static)
    if event is None or T is None or event.stamp_ns not in trial.frames:
        return None
    x, y, z = (T @ np.array([*event.body["p_base"], 1.0]))[:3]
    intr = trial.frames[event.stamp_ns].intrinsics
    return event.stamp_ns, (intr.fx * x / z + intr.cx, intr.fy * y / z + intr.cy)


def render(bag: Path, out: Path) -> BagView:
    """Draw the trial in `bag` into the PNG `out`."""
    import matplotlib  # noqa: PLC0415  (the sim extra; only this tool draws)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    trial = read_trial(bag)
    topics, series = _series(bag)
    t0 = min([e.stamp_ns for e in trial.events] + [c.stamp_ns for c in trial.currents[:1]])

    def seconds(ns: int) -> float:
        return (ns - t0) / 1e9

    fig = plt.figure(figsize=(14, 9), dpi=80)
    grid = fig.add_gridspec(3, 3, height_ratios=(1.1, 1, 1), width_ratios=(1, 1, 1.1))
    target = _target_pixel(trial, series["/tf_static"])
    final = trial.first("final_frame")
    start_stamp = target[0] if target else min(trial.frames, default=None)
    for col, (title, stamp) in enumerate(
        (("I_s and the grasp target", start_stamp), ("I_f", final.stamp_ns if final else None))
    ):
        ax = fig.add_subplot(grid[0, col])
        ax.set_title(title)
        ax.axis("off")
        if stamp is not None and stamp in trial.frames:
            ax.imshow(trial.frames[stamp].rgb)
            if col == 0 and target is not None:
                ax.plot(*target[1], marker="+", color="red", markersize=18, markeredgewidth=2)
        else:
            ax.text(0.5, 0.5, "no frame in the bag", ha="center", transform=ax.transAxes)

    table = fig.add_subplot(grid[0, 2])
    table.axis("off")
    rows = [f"{t:<42s}{n:>6d}  {ty.split('/')[-1]}" for t, (ty, n) in topics.items()]
    table.text(0, 1, "topic                                      count  type\n" + "\n".join(rows),
               family="monospace", fontsize=7, va="top")  # fmt: skip
    table.set_title(f"{bag.name} ({len(trial.paths)} split{'s' if len(trial.paths) > 1 else ''})")

    currents = fig.add_subplot(grid[1, :])
    if trial.currents:
        t = [seconds(c.stamp_ns) for c in trial.currents]
        amps = np.abs(np.array([c.amps for c in trial.currents]))
        for j in range(amps.shape[1]):
            (line,) = currents.plot(t, amps[:, j], lw=0.8, label=f"joint {j + 1}")
            if trial.thresholds_a is not None:
                currents.axhline(trial.thresholds_a[j], color=line.get_color(), ls="--", lw=0.6)
    currents.set_ylabel("|current| (A); dashed: trip")
    currents.legend(loc="upper right", ncol=6, fontsize=7)

    base = fig.add_subplot(grid[2, :], sharex=currents)
    commands = series["/base/cmd_vel"]
    if commands:
        base.plot([seconds(s) for s, _ in commands], [c.twist.linear.x for _, c in commands], lw=0.8,
                  label="commanded vx")  # fmt: skip
        base.plot([seconds(s) for s, _ in commands], [c.twist.linear.y for _, c in commands], lw=0.8,
                  label="commanded vy")  # fmt: skip
    wheel = series["/odom/wheel"]
    if wheel:
        base.plot([seconds(s) for s, _ in wheel], [o.twist.twist.linear.x for _, o in wheel], lw=0.8,
                  ls=":", label="wheel odometry vx")  # fmt: skip
    base.set_ylabel("base (m/s)")
    base.set_xlabel("time since the trial started (s)")
    base.legend(loc="upper right", fontsize=7)
    shown: list[str] = []
    for event in trial.events:
        if event.kind in ("trial_started", "trial_ended", "phases"):
            continue
        shown.append(event.kind)
        for ax in (currents, base):
            ax.axvline(seconds(event.stamp_ns), color="grey", lw=0.6)
        label = event.kind if event.kind != "reward" else f"reward {event.body.get('value')}"
        height = 1.01 + 0.07 * (len(shown) % 3)  # events of one instant stagger, not overprint
        currents.text(seconds(event.stamp_ns), height, label, fontsize=7,
                      transform=currents.get_xaxis_transform())  # fmt: skip
    fig.suptitle(f"trial {trial.trial_index} of run {trial.custom.get('owmm.run_id', '?')!r}", y=0.995)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return BagView(
        topics=topics,
        current_samples=len(trial.currents),
        base_commands=len(commands),
        events=tuple(shown),
        target_px=None if target is None else target[1],
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.bag_view", description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="a trial's bag folder (runs/<run>/bags/<trial>)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args(argv)
    view = render(args.bag, args.out)
    print(f"{args.out}: {len(view.topics)} topics, {view.current_samples} current reports, {view.events}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
