"""The mock controller as a separate process, for tests and benchmarks: start it, talk to it, stop it."""

from __future__ import annotations

import json
import select
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from firmware_shims.xarm.server import ControlClient


@dataclass
class MockProcess:
    """A running `python -m firmware_shims.xarm` and a client of its control port."""

    ip: str
    control: ControlClient
    process: subprocess.Popen[str]

    def status(self) -> dict[str, Any]:
        result: dict[str, Any] = self.control.call("status")
        return result

    def stop(self) -> None:
        self.control.close()
        self.process.terminate()
        try:
            self.process.wait(5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5)
        if self.process.stdout is not None:
            self.process.stdout.close()


def start_mock(
    ip: str, extra: Sequence[str] = (), ready_timeout_s: float = 20.0, control_timeout_s: float = 5.0
) -> MockProcess:
    """Start the mock on `ip`, await its ready line (sent once every port listens), connect its control port.

    `control_timeout_s` bounds each control call; `RuntimeError` with the reason if any step fails.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_shims.xarm", "--ip", ip, *extra], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], ready_timeout_s)
    line = proc.stdout.readline() if ready else ""
    info = json.loads(line) if line.startswith("{") else {"ready": False, "error": "no ready line"}
    if info.get("ready"):
        try:
            return MockProcess(ip, ControlClient(ip, timeout_s=control_timeout_s), proc)
        except OSError as err:
            info = {"error": f"control port: {err}"}
    proc.terminate()
    proc.wait(5)
    proc.stdout.close()
    raise RuntimeError(f"the xArm mock on {ip} did not start: {info.get('error')}")
