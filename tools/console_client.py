"""A small client of the operator console's HTTP interface (agent/console), for the tests that run
`owmm adapt` with the console on and for tools/console_screenshots.py: a free port, the event stream,
a control's POST, and the wait for a console that opens before the robot."""

from __future__ import annotations

import json
import socket
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def events(url: str, *, timeout_s: float) -> Iterator[dict[str, Any]]:
    """The snapshots the console's event stream (`/events`) sends, until the server ends it."""
    with urllib.request.urlopen(url, timeout=timeout_s) as stream:
        for line in stream:
            if line.startswith(b"data: "):
                yield json.loads(line.removeprefix(b"data: "))


def events_when_listening(
    url: str, child: subprocess.Popen[bytes], *, timeout_s: float
) -> Iterator[dict[str, Any]]:
    """`events`, once the console listens (it opens before the robot, so the first tries may be
    refused), until the run ends; an agent that exits first or a console silent for `timeout_s` raises."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            yield from events(url, timeout_s=timeout_s)
            return
        except urllib.error.URLError:
            if child.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.2)  # not listening yet: nothing to await but the port


def post_control(
    url: str, control: str, body: dict[str, Any] | None = None, *, timeout_s: float
) -> tuple[int, str]:
    """POST one of the console's controls (`control`: its X-Owmm-Console header, e.g. "stop",
    "correct"); the answer's status and body, a refusal (e.g. 409) included."""
    data = b"" if body is None else json.dumps(body).encode()
    request = urllib.request.Request(url, method="POST", data=data, headers={"X-Owmm-Console": control})
    try:
        with urllib.request.urlopen(request, timeout=timeout_s) as answer:
            return answer.status, answer.read().decode().strip()
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode().strip()
