"""The robot as the agent sees it: one bundle of devices, opened and closed together.

Backends are found by name through the `owmm.robots` entry-point group (python-can's pattern for
out-of-tree interfaces), so the agent never imports the harness: `sim` is the pybullet robot the
harness registers, `hardware` is the real drivers (on the robot, or against the firmware shims).
Every entry is a `RobotFactory`: it takes one `RobotRequest` and returns the unopened `Robot`, so the
caller never asks which backend it has.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol

from agent.arm.interface import Arm
from agent.base.interface import MobileBase
from agent.camera.interface import Camera
from agent.clock import Clock
from agent.errors import ConfigError
from agent.lifecycle import Lifecycle
from agent.odometry.interface import PoseSource
from agent.safety import SafetyMonitor
from agent.taps import Tap, TapHub, TappedCamera, TappedPoseSource
from agent.types import GraspTarget

log = logging.getLogger(__name__)

ROBOTS_GROUP = "owmm.robots"


class SimulationAccess(Protocol):
    """Privileged hooks only a simulator has. The agent uses them only where they are marked as such:
    the oracle reward, the privileged grasp target until perception lands, whether the object is
    closed (what the robot asks its operator), and putting the object back (the simulated operator,
    or `[adapt] close_routine = "sim_reset"`)."""

    def object_success(self) -> bool: ...

    def object_closed(self) -> bool: ...

    def privileged_grasp_target(self) -> GraspTarget: ...

    def close_object(self) -> None: ...


@dataclass
class Robot(Lifecycle):
    """The devices of one robot and the clock they run on.

    `taps` is the one hub every device reports to; `attach_tap` adds an observer (the recorder).
    """

    clock: Clock
    safety: SafetyMonitor
    base: MobileBase
    arm: Arm
    camera: Camera
    visual_odometry: PoseSource | None = None
    sim: SimulationAccess | None = None
    _opened: list[Lifecycle] = field(default_factory=list, repr=False)
    taps: TapHub = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.taps = TapHub(self.clock)

    def attach_tap(self, tap: Tap) -> None:
        """Let `tap` observe every device and the loop. Before `open()`: the camera and the visual
        odometry are wrapped so that what the agent reads is what the tap sees."""
        if self.is_open:
            raise RuntimeError("attach taps before the robot is opened")
        if not self.taps.taps:
            self.base.tap = self.arm.tap = self.taps
            self.camera = TappedCamera(self.camera, self.taps)
            if self.visual_odometry is not None:
                self.visual_odometry = TappedPoseSource(self.visual_odometry, self.taps)
        self.taps.add(tap)
        tap.safety_limits(self.safety.thresholds_a)  # `owmm replay` re-runs the monitor on these

    def _open(self) -> None:
        try:
            for device in self._devices():
                device.open()
                self._opened.append(device)
        except BaseException:
            self._close()
            raise

    def _close(self) -> None:
        # Stop motion first, then release in reverse order of opening.
        for mover in (self.base, self.arm):
            try:
                mover.stop()
            except Exception:
                log.exception("stopping %s failed during close", type(mover).__name__)
        closed = 0
        while self._opened:
            device = self._opened.pop()
            try:
                device.close()
                closed += 1
            except Exception:
                log.exception("closing %s failed", type(device).__name__)
        log.info("robot closed: base and arm commanded zero, %d devices closed", closed)

    def _devices(self) -> list[Lifecycle]:
        """In opening order: the sensors first, the movers last. A sensor's open can hold the GIL for
        seconds (a replay camera reads and decodes its bag), and the base's and the arm's threads must
        not be starved by it once they run: their feedback would age past the staleness bounds."""
        devices: list[Lifecycle] = [self.camera]
        if self.visual_odometry is not None:
            devices.append(self.visual_odometry)
        return [*devices, self.arm, self.base]

    def stop_all(self) -> None:
        self.base.stop()
        self.arm.stop()


@dataclass(frozen=True, kw_only=True)
class RobotRequest:
    """What a robot backend is opened from; each backend reads the fields it needs.

    `object_id` names the object in front of the robot (the simulator builds it; real hardware has the
    one it stands at and ignores it), `seed` seeds what the backend randomises (the simulated start pose
    and sensor noise), and `hardware_config` is the hardware backend's TOML file (a backend that needs
    none does not read it, and logs that it did not).
    """

    object_id: str
    seed: int
    hardware_config: Path | None = None

    def __post_init__(self) -> None:
        if not self.object_id:
            raise ConfigError("RobotRequest.object_id is empty: name the object in front of the robot")
        if not 0 <= self.seed < 2**63:
            raise ConfigError(f"RobotRequest.seed = {self.seed!r}: expected an integer in [0, 2**63)")


RobotFactory = Callable[[RobotRequest], Robot]


def robot_backends() -> dict[str, str]:
    """Names of the registered robot backends and where they live (`module:function`)."""
    return {ep.name: ep.value for ep in entry_points(group=ROBOTS_GROUP)}


def open_backend(name: str, request: RobotRequest) -> Robot:
    """The unopened robot of backend `name` (`config.robot.backend`), built from `request`."""
    return load_robot_factory(name)(request)


def load_robot_factory(name: str) -> RobotFactory:
    """The factory registered under `name`; `ConfigError` naming the choices if there is none."""
    for ep in entry_points(group=ROBOTS_GROUP):
        if ep.name == name:
            factory: Any = ep.load()
            return factory  # type: ignore[no-any-return]
    raise ConfigError(f"robot.backend = {name!r}: expected one of {sorted(robot_backends())}")
