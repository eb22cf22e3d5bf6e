"""`owmm adapt` with the operator console on, in a subprocess on the simulated robot: the console is
fed by the robot's taps and the loop's callbacks, and its stop control stops the run as SIGTERM does."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import urllib.request
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from agent.service.exits import exit_for_signal

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 180.0  # only so that a child that hangs fails the test instead of hanging the suite
TOKEN = "a-test-token-0123456789"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _messages(url: str) -> Iterator[dict[str, Any]]:
    """The snapshots the event stream sends, until the server ends it."""
    with urllib.request.urlopen(url, timeout=WAIT_S) as stream:
        for line in stream:
            if line.startswith(b"data: "):
                yield json.loads(line.removeprefix(b"data: "))


def test_the_console_follows_the_run_and_its_stop_control_stops_it_as_sigterm_does(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    port = _free_port()
    with_console = tmp_path / "console.toml"
    with_console.write_text(
        config.read_text()
        + f'\n[console]\nenabled = true\nbind = "0.0.0.0"\nport = {port}\ntoken = "{TOKEN}"\n'
    )
    notify_name = f"@owmm-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(b"\0" + notify_name[1:].encode())
        notify.settimeout(WAIT_S)
        child = subprocess.Popen(
            [sys.executable, "-m", "agent", "--config", str(with_console), "adapt", "--object", "D1",
             "--iterations", "1", "--rollouts", "3", "--checkpoint", str(checkpoint), "--demos", str(demos),
             "--run-dir", str(tmp_path / "run"), "--reward", "sim"],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "NOTIFY_SOCKET": notify_name},
        )  # fmt: skip
        try:
            while b"READY=1" not in notify.recv(4096):  # the console opens before the robot
                pass
            phases: set[str] = set()
            stopped: dict[str, Any] | None = None
            for state in _messages(f"http://127.0.0.1:{port}/events?token={TOKEN}"):
                phases.add(state["phase"])
                if stopped is None and state["curve"] and state["start"] and state["final"]:
                    stopped = state  # trial 1 is committed, with its I_s and I_f: stop the robot
                    post = urllib.request.Request(
                        f"http://127.0.0.1:{port}/stop?token={TOKEN}",
                        method="POST",
                        data=b"",
                        headers={"X-Owmm-Console": "stop"},
                    )
                    with urllib.request.urlopen(post, timeout=WAIT_S) as answer:
                        assert answer.status == 202
                last = state
            _, err = child.communicate(timeout=WAIT_S)
        finally:
            child.kill()
            child.wait()
    stderr = err.decode(errors="replace")
    assert child.returncode == exit_for_signal(signal.SIGTERM), stderr
    assert "stopped by SIGTERM: motion zeroed and devices closed" in stderr
    assert stopped is not None
    assert stopped["object_id"] == "D1"
    assert stopped["start"]["target"] is not None
    assert stopped["curve"][0]["trial_number"] == 1
    assert len(phases) > 1  # it followed the run (which phases depends on when the page looked)
    assert last["stopped"] is True
    assert last["stop_reason"].startswith("stopped on request")
