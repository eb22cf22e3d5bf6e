"""The `[console]` config table: whether the operator's page is served, where, and with what token."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from agent.ranges import bounded, check_ranges

LOOPBACK_NAMES = frozenset({"localhost"})
MIN_TOKEN_CHARS = 16  # a guessable token is no better than none on a shared network


def is_loopback(address: str) -> bool:
    """Whether `address` (an IP literal or "localhost") is reachable from this machine only."""
    if address in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything, so it counts as beyond localhost


@dataclass(frozen=True, kw_only=True)
class ConsoleConfig:
    """The page at `http://<bind>:<port>/`. Off unless `enabled` (the robot's template turns it on).

    Bound beyond localhost, anyone on the network could watch and stop the robot, so a `token` of at
    least 16 characters is then required: every request must carry it (`?token=` or
    `Authorization: Bearer`). `port = 0` takes any free port (tests).
    """

    enabled: bool = False
    bind: str = "127.0.0.1"
    port: int = bounded(8026, 0, 65535, "", "a TCP port; 0 = any free one")
    token: str = ""

    def __post_init__(self) -> None:
        check_ranges(self)
        if not self.bind:
            raise ValueError("bind = '': expected an IP address or 'localhost'")
        if self.token and len(self.token) < MIN_TOKEN_CHARS:
            raise ValueError(f"token: {len(self.token)} characters; expected at least {MIN_TOKEN_CHARS}")
        if not is_loopback(self.bind) and not self.token:
            raise ValueError(
                f"bind = {self.bind!r} listens beyond localhost: set token (at least "
                f"{MIN_TOKEN_CHARS} characters) so that only the operator can see and stop the robot"
            )
