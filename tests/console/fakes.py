"""A fake feed for the console tests: the calls the robot's taps and the loop make during a trial."""

from __future__ import annotations

import numpy as np

from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.console.config import ConsoleConfig
from agent.console.console import Console
from agent.console.feed import ConsoleFeed
from agent.console.server import ConsoleServer
from agent.console.state import ConsoleState, RunInfo
from agent.safety import JointCurrents

TOKEN = "a-test-token-0123456789"
T_BASE_CAM = np.array(  # camera 1 m up, looking along the base's +x (z forward, x right, y down)
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
)


def run_info() -> RunInfo:
    return RunInfo(
        object_id="D1",
        iterations=2,
        rollouts_per_iteration=3,
        reward_kind="button",
        window_s=30.0,
        press_meaning=(("KEY_PAGEDOWN", "opened: reward +1"), ("KEY_PAGEUP", "not opened: reward 0")),
    )


def frame(seq: int, shade: int = 90) -> RGBDFrame:
    rgb = np.full((48, 64, 3), shade, dtype=np.uint8)
    depth = np.ones((48, 64), dtype=np.float32)
    return RGBDFrame(
        seq * 1000, seq, rgb, depth, CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0)
    )


def console(config: ConsoleConfig, *, stops: list[int] | None = None) -> Console:
    state = ConsoleState(run_info())
    feed = ConsoleFeed(state)
    server = ConsoleServer(
        config, state, T_base_cam=T_BASE_CAM, stop=lambda: stops.append(1) if stops is not None else None
    )
    return Console(server, feed)


def play_to_reward_window(feed: ConsoleFeed) -> None:
    """Trial 1 up to its reward phase: I_s with a target, arm currents, I_f, then the window opens."""
    feed.safety_limits((3.0, 3.0, 3.0, 2.0, 2.0, 1.5))
    feed.phase("perceive", 0, 0)
    feed.camera_frame(frame(7))
    feed.event(7000, "grasp_target", {"frame_seq": 7, "view": 0, "p_base": (1.0, 0.0, 1.0),
                                      "n_base": (-1.0, 0.0, 0.0), "source": "privileged"})  # fmt: skip
    feed.joint_currents(JointCurrents(7100, (0.5, 1.0, 0.2, 0.1, 0.1, 0.05)))
    feed.phase("execute", 0, 0)
    feed.camera_frame(frame(9, shade=160))
    feed.event(9000, "final_frame", {"frame_seq": 9})
    feed.phase("reward", 0, 0)
