"""Both firmware shims as processes of their own, for a whole agent process to drive over the wire.

The Ranger emulator answers on a python-can bus that other processes share (`udp_multicast` where the
kernel has no CAN, `socketcan` on a vcan0), and the xArm mock on port 502 of a loopback address. A
hardware TOML written from a template (tests/e2e/hardware_shims.toml) points the agent's drivers at
them. Benchmarks and the fixture recorder use this; the e2e tier has its own pytest fixtures.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from firmware_shims.ranger.process import EmulatorProcess
from firmware_shims.xarm.process import MockProcess, start_mock

MULTICAST_GROUP = "239.74.163.2"  # python-can's default IPv4 group for udp_multicast
XARM_MOCK_IP = "127.0.0.77"


@dataclass(frozen=True, kw_only=True)
class ShimRig:
    """Where the shims listen: the CAN bus the emulator answers on, and the mock's loopback address."""

    can_interface: str = "udp_multicast"
    can_channel: str = MULTICAST_GROUP
    xarm_ip: str = XARM_MOCK_IP
    emulator_args: tuple[str, ...] = ()  # e.g. lower publish rates for a guest kernel


@dataclass
class RunningShims:
    """The two shim processes of a `ShimRig`; the mock's control client is `xarm.control`."""

    rig: ShimRig
    ranger: EmulatorProcess
    xarm: MockProcess


def why_shims_cannot_run(rig: ShimRig) -> str | None:
    """Why this machine cannot host `rig`, or None: udp_multicast needs msgpack, port 502 needs root."""
    if rig.can_interface == "udp_multicast":
        try:
            import msgpack  # noqa: F401, PLC0415
        except ImportError:
            return "python-can's udp_multicast bus needs msgpack (pip install msgpack)"
    if os.geteuid() != 0:
        return "the xArm mock listens on port 502, which needs root"
    return None


@contextlib.contextmanager
def running_shims(rig: ShimRig, *, cwd: Path | None = None) -> Iterator[RunningShims]:
    """Start the Ranger emulator, then the xArm mock; stop both on exit (the emulator by its control)."""
    ranger = EmulatorProcess.start(
        ["--interface", rig.can_interface, "--channel", rig.can_channel, *rig.emulator_args], cwd=cwd
    )
    mock: MockProcess | None = None
    try:
        mock = start_mock(rig.xarm_ip, ready_timeout_s=60.0, control_timeout_s=30.0)
        yield RunningShims(rig, ranger, mock)
    finally:
        if mock is not None:
            mock.stop()
        ranger.close()


def hardware_toml(template: Path, rig: ShimRig, *, paths: Sequence[str], visual_odometry: bool) -> str:
    """`template` (a hardware TOML for vcan0 and 127.0.0.1) pointed at `rig`, with each quoted relative
    path in `paths` made absolute against the template's folder. Without `visual_odometry` the T265 is
    off (a recorded T265 stream at rest disagrees with a base that moves). `RuntimeError` if the template
    no longer holds a line this rewrites, so a changed template is never half applied."""
    text = template.read_text()
    folder = template.resolve().parent
    swaps = [
        ('interface = "socketcan"', f'interface = "{rig.can_interface}"'),
        ('channel = "vcan0"', f'channel = "{rig.can_channel}"'),
        ('ip = "127.0.0.1"', f'ip = "{rig.xarm_ip}"'),
        *((f'"{p}', f'"{_absolute(folder, p)}') for p in paths),
    ]
    if not visual_odometry:
        swaps.append(('[visual_odometry]\nbackend = "replay"', '[visual_odometry]\nbackend = "none"'))
    for old, new in swaps:
        if old not in text:
            raise RuntimeError(f"{template} has no {old!r} any more")
        text = text.replace(old, new)
    return text


def _absolute(folder: Path, relative: str) -> str:
    """`relative` against `folder`; a trailing slash (a path's leading part) is kept."""
    return str((folder / relative).resolve()) + ("/" if relative.endswith("/") else "")
