"""Shared fixtures for `vcan` tests anywhere under tests/: the vcan0 channel and control of its link state.

Registered suite-wide from tests/conftest.py (`pytest_plugins`); tests/vcan/run.py provides the vcan0.
"""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

VCAN_CHANNEL = "vcan0"


class VcanLink:
    """Takes a vcan interface down and up (`ip link set`), for tests of how drivers meet a dead bus."""

    def __init__(self, channel: str) -> None:
        self.channel = channel

    @property
    def is_up(self) -> bool:
        flags = int(Path("/sys/class/net", self.channel, "flags").read_text(), 16)
        return bool(flags & 0x1)  # IFF_UP

    def down(self) -> None:
        self._set("down")

    def up(self) -> None:
        self._set("up")

    def _set(self, state: str) -> None:
        done = subprocess.run(
            ["ip", "link", "set", self.channel, state], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            pytest.fail(f"`ip link set {self.channel} {state}` failed: {done.stderr.strip()}")


@pytest.fixture
def vcan_channel() -> str:
    """The kernel vcan interface; fails (never skips) where there is none: run through tests/vcan/run.py."""
    try:
        socket.if_nametoindex(VCAN_CHANNEL)
    except OSError:
        pytest.fail(
            f"no {VCAN_CHANNEL} on this kernel: run the vcan tier with `.venv/bin/python tests/vcan/run.py`"
            " (or `make test-vcan`), which boots User-Mode Linux where the kernel has no CAN"
        )
    return VCAN_CHANNEL


@pytest.fixture
def vcan_link(vcan_channel: str) -> Iterator[VcanLink]:
    """Control of vcan0's link state; the link is up when the test starts and is brought up again after it."""
    link = VcanLink(vcan_channel)
    if not link.is_up:
        link.up()
    yield link
    if not link.is_up:
        link.up()
