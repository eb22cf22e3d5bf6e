"""systemd's notify protocol (sd_notify(3)): one datagram of `KEY=value` lines to `$NOTIFY_SOCKET`.

No library: `sdnotify` on PyPI has had no release since 2017, and `systemd-python` builds against
libsystemd's headers; the protocol is a few bytes on an AF_UNIX datagram socket. Without
`$NOTIFY_SOCKET` (not under systemd, or the unit is not `Type=notify`) sending does nothing.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


def notify_payload(*, ready: bool = False, status: str | None = None, watchdog: bool = False) -> bytes:
    """The datagram for these fields, in sd_notify's format (newline-separated assignments)."""
    lines: list[str] = []
    if ready:
        lines.append("READY=1")
    if status is not None:
        lines.append("STATUS=" + status.replace("\n", " "))  # one line: a newline would end the field
    if watchdog:
        lines.append("WATCHDOG=1")
    if not lines:
        raise ValueError("a notification needs at least one field")
    return ("\n".join(lines) + "\n").encode()


def socket_address(value: str) -> str | bytes:
    """`$NOTIFY_SOCKET` as a `connect()` address: a path, or `@name` for the abstract namespace."""
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    if not value.startswith("/"):
        raise ValueError(f"NOTIFY_SOCKET = {value!r}: expected an absolute path or @name")
    return value


class Notifier:
    """Sends notifications to systemd; a notification that cannot be sent is logged, never raised:
    the robot must not stop because its supervisor's socket went away (a missed WATCHDOG=1 is the
    supervisor's to act on)."""

    def __init__(self, address: str | None) -> None:
        self.address = None if not address else socket_address(address)

    @classmethod
    def from_environment(cls) -> Notifier:
        return cls(os.environ.get("NOTIFY_SOCKET"))

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, payload: bytes) -> None:
        if self.address is None:
            return
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                sock.connect(self.address)
                sock.sendall(payload)
        except OSError as err:
            log.warning("could not notify systemd at %r: %s", self.address, err)
