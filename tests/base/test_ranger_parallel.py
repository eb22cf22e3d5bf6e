"""Crab (parallel-mode) motion of the driver against the emulator's ground truth, open and closed loop.

The emulator moves the body at speed·(cosφ, sinφ) for a 0x111 (speed, heading) in parallel mode (spec
§3, §4), and the driver's odometry reads 0x221 the same way; a command mapping that mirrors vy when
reversing sends the base the wrong way and makes a return to a pose fed back by that odometry diverge.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator

import can
import pytest

from agent.base.interface import BaseLimits
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.clock import WallClock
from agent.odometry.ekf import FusionConfig, OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.return_to_start import ResetConfig, ResetError, ReturnToStart
from agent.types import BodyTwist, Pose2D
from firmware_shims.ranger.emulator import RangerEmulator
from tests.base.rig import wait_until

pytestmark = pytest.mark.unit

TIMEOUT = 30.0  # s for an awaited event: generous for a loaded machine, returns as soon as it happens
TRAVEL = 0.05  # m the truth must move before a direction is judged
_channels = itertools.count()


@pytest.fixture
def channel() -> str:
    return f"ranger-parallel-{next(_channels)}"


@pytest.fixture
def emulator(channel: str) -> Iterator[RangerEmulator]:
    with RangerEmulator(lambda: can.Bus(interface="virtual", channel=channel)) as emu:
        yield emu


@pytest.fixture
def base(emulator: RangerEmulator, channel: str) -> Iterator[RangerBase]:
    # state_max_age 2 s: a loaded machine can stall the receive thread past the 0.5 s default.
    config = RangerConfig(
        interface="virtual", channel=channel, limits=BaseLimits(max_linear_speed=0.5), state_max_age=2.0
    )
    with RangerBase(config) as b:
        yield b


def _truth(emulator: RangerEmulator) -> Pose2D:
    s = emulator.snapshot()
    return Pose2D(s["x"], s["y"], s["yaw"])


def _drive_until(base: RangerBase, twist: BodyTwist, done: Callable[[], bool], what: str) -> None:
    """Stream `twist` (within the driver's hold time) until `done`, then stop; bounded in wall time."""

    def step() -> bool:
        if done():
            return True
        base.set_twist(twist)
        return False

    try:
        wait_until(step, TIMEOUT, what)
    finally:
        base.stop()


def _await_rest(emulator: RangerEmulator) -> None:
    def at_rest() -> bool:
        s = emulator.snapshot()
        return bool(s["vx"] == 0.0 and s["vy"] == 0.0 and s["wz"] == 0.0)

    wait_until(at_rest, TIMEOUT, "the emulated base to stand still")


def _moved(emulator: RangerEmulator, start: Pose2D, distance: float) -> Callable[[], bool]:
    def check() -> bool:
        now = _truth(emulator)
        return math.hypot(now.x - start.x, now.y - start.y) >= distance

    return check


@pytest.mark.parametrize("before", [0.2, -0.2], ids=["after-forward", "after-backward"])
@pytest.mark.parametrize("vx", [0.15, 0.0, -0.15], ids=["vx+", "vx0", "vx-"])
@pytest.mark.parametrize("vy", [0.1, -0.1], ids=["vy+", "vy-"])
def test_a_crab_twist_moves_the_base_the_way_it_asks(
    emulator: RangerEmulator, base: RangerBase, before: float, vx: float, vy: float
) -> None:
    origin = _truth(emulator)
    _drive_until(base, BodyTwist(before, 0.0, 0.0), _moved(emulator, origin, TRAVEL), "the first leg")
    _await_rest(emulator)
    start = _truth(emulator)
    _drive_until(base, BodyTwist(vx, vy, 0.0), _moved(emulator, start, TRAVEL), "the crab leg")
    end = _truth(emulator)
    # World and body frames agree here: straight Ackermann and parallel mode leave the yaw at zero.
    assert abs(end.yaw) < 1e-3
    moved = math.atan2(end.y - start.y, end.x - start.x)
    asked = math.atan2(vy, vx)
    assert abs(math.remainder(moved - asked, 2.0 * math.pi)) < 0.15, (
        f"asked ({vx}, {vy}) after vx = {before}: the base moved "
        f"({end.x - start.x:+.3f}, {end.y - start.y:+.3f}) m"
    )


def test_return_to_start_after_driving_out_and_sideways_reaches_the_goal(
    emulator: RangerEmulator, base: RangerBase
) -> None:
    clock = WallClock()
    wait_until(lambda: base.state().motion is not None, TIMEOUT, "the first 0x221")
    # The odom frame starts where the base stands now (the emulator's origin), as at a trial's start.
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None)
    origin = _truth(emulator)
    _drive_until(base, BodyTwist(0.2, 0.0, 0.0), _moved(emulator, origin, 0.3), "the drive out")
    _await_rest(emulator)
    aside = _truth(emulator)
    _drive_until(base, BodyTwist(0.0, 0.1, 0.0), _moved(emulator, aside, 0.15), "the side step")
    _await_rest(emulator)
    controller = ReturnToStart(base, odometry, clock, ResetConfig(time_limit_s=TIMEOUT))
    goal = Pose2D(0.02, -0.03, 0.05)  # a perturbed start: behind and to the right of where it stands
    started = time.monotonic()
    outcome = "reached"
    try:
        controller.drive_to(goal)
    except ResetError as err:
        outcome = f"{type(err).__name__}: {err}"
    end = _truth(emulator)
    error = end.relative_to(goal)
    where = (
        f"{outcome} after {time.monotonic() - started:.1f} s; the emulator's truth is "
        f"({end.x:+.3f}, {end.y:+.3f}, {end.yaw:+.3f}) for the goal {tuple(goal)}"
    )
    assert math.hypot(error.x, error.y) < 0.02, where
    assert abs(error.yaw) < 0.02, where
