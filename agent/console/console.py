"""`Console`: the feed (the tap and the loop's callbacks), the snapshot and the server, as one
lifecycle; `attach_console` builds it from the config and attaches it to an unopened robot."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agent.console.feed import ConsoleFeed
from agent.console.server import ConsoleServer
from agent.console.state import ConsoleState, RunInfo
from agent.lifecycle import Lifecycle
from agent.loop.corrections import RewardCorrections
from agent.perception.calibration_files import load_camera_calibration

if TYPE_CHECKING:
    from agent.config import AgentConfig
    from agent.rewards.config import RewardConfig
    from agent.robot import Robot


class Console(Lifecycle):
    """Opening it starts the page; closing it sends each page the last state, then stops serving.
    `corrections` is the mailbox of "correct the last reward" that the loop drains."""

    def __init__(self, server: ConsoleServer, feed: ConsoleFeed) -> None:
        self.server = server
        self.feed = feed
        self.corrections = server.corrections

    def _open(self) -> None:
        self.server.open()

    def _close(self) -> None:
        self.server.close()


def run_info(config: AgentConfig, *, object_id: str) -> RunInfo:
    reward = config.reward
    return RunInfo(
        object_id=object_id,
        iterations=config.adapt.iterations,
        rollouts_per_iteration=config.adapt.rollouts_per_iteration,
        reward_kind=reward.kind,
        window_s=reward.button.window_s if reward.kind == "button" else None,
        press_meaning=press_meaning(reward),
    )


def press_meaning(reward: RewardConfig) -> tuple[tuple[str, str], ...]:
    """What each of the operator's answers records, in the words of the reward source that asks."""
    if reward.kind == "button":
        b = reward.button
        return (
            (" / ".join(b.success_keys), "opened: reward +1 (the policy is taught to do this again)"),
            (" / ".join(b.failure_keys), "not opened: reward 0"),
            (" / ".join(b.violation_keys), "unsafe: reward -1 (the policy is taught to avoid this)"),
        )
    if reward.kind == "terminal":
        return (("+1 / 0 / -1 at the terminal", "opened / not opened / unsafe"),)
    return ()


def attach_console(robot: Robot, config: AgentConfig, *, object_id: str) -> Console | None:
    """The unopened console attached to the unopened `robot` when `[console] enabled`; else None."""
    if not config.console.enabled:
        return None
    T_base_cam = None
    if config.grasp.calibration_path is not None:  # to draw the grasp target on I_s
        calibration = load_camera_calibration(config.grasp.calibration_path)
        T_base_cam = np.asarray(calibration.T_base_cam, dtype=np.float64)
    state = ConsoleState(run_info(config, object_id=object_id))
    feed = ConsoleFeed(state)
    robot.attach_tap(feed)
    corrections = RewardCorrections()
    server = ConsoleServer(config.console, state, T_base_cam=T_base_cam, corrections=corrections)
    return Console(server, feed)
