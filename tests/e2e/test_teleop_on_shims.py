"""A teleoperated demonstration on the hardware robot against both shims (vcan0, loopback TCP): the
recorder, the real drivers and the real protocols, driven by a recorded gamepad stream that replays a
known-good demonstration, and the episode read back.

What a CI machine cannot supply is replaced as in the loop's tests: a fixed grasp target in front of the
arm (no door to perceive). The stream: begin, grasp at g = 0, Open c = -0.3, Open c = -0.5 (two pulls
backwards, 0.4 m in all), mark opened, and answer "closed" when asked after the return to start.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from pathlib import Path

import pytest

from agent.adapters import resetter_for_robot
from agent.cli.demos_cmd import calibration_in_force
from agent.config import AgentConfig
from agent.episodes import load_episodes
from agent.hardware import HardwareConfig, VisualOdometrySelection, open_hardware_robot
from agent.teleop.controls import Command, events_for
from agent.teleop.input import RecordedEvents
from agent.teleop.session import DemoRecorder
from agent.types import PrimitiveType
from firmware_shims.xarm.process import MockProcess
from tests.e2e.conftest import CONFIG_PATH
from tests.e2e.shims import RangerEmulatorProcess, close_within
from tests.e2e.stand_ins import FixedGraspTarget

pytestmark = [pytest.mark.vcan, pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(300)]

C = Command
KNOWN_GOOD = [
    C.PREVIEW,  # begin
    C.PREVIEW,  # the grasp at g = 0
    C.ACCEPT,
    *[C.UP] * 4,  # Open, from its default -0.5 to -0.3
    C.PREVIEW,
    C.ACCEPT,
    C.PREVIEW,  # Open at its default -0.5
    C.ACCEPT,
    C.OPENED,
    C.ACCEPT,  # "closed?" after the return to start: yes
]


class _Truth:
    """The emulator's ground truth, polled while the demonstration runs."""

    def __init__(self, ranger: RangerEmulatorProcess) -> None:
        self.ranger = ranger
        self.samples: list[tuple[float, float]] = []  # (x, vx)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-ranger-truth", daemon=True)

    def _run(self) -> None:
        while not self._done.wait(0.1):
            state = self.ranger.snapshot()
            self.samples.append((state["x"], state["vx"]))

    def __enter__(self) -> _Truth:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(30.0)


def test_a_recorded_gamepad_demonstration_over_the_real_protocols_reads_back_as_an_episode(
    tmp_path: Path,
    ranger: RangerEmulatorProcess,
    xarm: MockProcess,
    hardware_config: HardwareConfig,
) -> None:
    config = dataclasses.replace(hardware_config, visual_odometry=VisualOdometrySelection(backend="none"))
    agent_config = AgentConfig()
    reader = RecordedEvents(events_for(KNOWN_GOOD))
    began_ns = xarm.control.call("now")
    robot = open_hardware_robot(config).open()
    try:
        with reader, _Truth(ranger) as truth:
            recorder = DemoRecorder(
                robot=robot,
                reader=reader,
                grasp_targets=FixedGraspTarget(),
                resetter=resetter_for_robot(robot, agent_config.odometry),
                config=agent_config.teleop,
                primitives=agent_config.primitives,
                loop=agent_config.adapt,
                num_primitives=2,
                object_id="shim-door",
                out=tmp_path / "demos",
                operator="e2e",
                calibration=calibration_in_force(agent_config, CONFIG_PATH),
            )
            attempts = recorder.record(1)
    finally:
        close_within(robot, "the hardware robot")
    assert [a.outcome for a in attempts] == ["saved"], attempts
    # every press was decoded and used, the last one answering "closed?" after the return to start
    assert recorder.decoder.commands == len(KNOWN_GOOD)
    (episode,) = load_episodes(tmp_path / "demos")
    assert (episode.source, episode.object_id, episode.operator) == ("teleop", "shim-door", "e2e")
    assert episode.types == (PrimitiveType.OPEN, PrimitiveType.OPEN)
    assert episode.params == (-0.3, -0.5)
    assert episode.grasp_offset == (0.0, 0.0, 0.0)
    assert dict(episode.extra)["grasp_target"] == "fixed-test-target"
    assert dict(episode.calibration)["robot_backend"] == "sim"  # the agent config's; the hardware file:
    assert len(dict(episode.calibration)["hardware_config_sha256"]) == 64
    assert episode.image_rgb.ndim == 3  # I_s from the replayed D435 stream
    # The arm reached for the handle over TCP: the mock logged moving commands during the demonstration.
    assert sum(nonzero for _, nonzero in xarm.control.call("command_log", since_ns=began_ns)) >= 10
    assert not xarm.status()["moving"]
    # The base pulled back about 0.4 m (0.15 m + 0.25 m) as the emulator's ground truth says, backwards
    # never faster than the preview's pull (c = -0.5 of the Open primitive's 0.25 m/s, at half speed:
    # 0.0625 m/s; the trial would pull at 0.125 m/s), and came back.
    xs = [x for x, _ in truth.samples]
    assert min(xs) < -0.3, truth.samples
    assert min(vx for _, vx in truth.samples) >= -0.0625 - 0.02, truth.samples
    final = ranger.snapshot()
    assert math.hypot(final["x"], final["y"]) <= 0.05, final
