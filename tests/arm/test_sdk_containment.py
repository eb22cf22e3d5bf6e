"""The SDK's process-wide side effects stay contained: no stdout, no socket default, no log handlers."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from tests.arm.conftest import MockProcess

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SCRIPT = textwrap.dedent(
    """
    import json, logging, socket, sys, time
    from agent.arm.xarm import XArm, XArmConfig
    from agent.safety import SafetyMonitor
    from agent.types import Twist3D
    from firmware_shims.xarm.server import ControlClient

    ip = sys.argv[1]
    with XArm(XArmConfig(ip=ip), safety=SafetyMonitor([50.0] * 6)) as arm:
        arm.set_ee_twist(Twist3D(vx=0.01), duration_s=0.05)
        after_connect = socket.getdefaulttimeout()
        with ControlClient(ip) as control:  # the SDK's report reconnect opens a socket from its thread
            control.call("drop_report")
        deadline = time.monotonic() + 8.0
        while arm.reports_ok and time.monotonic() < deadline:
            time.sleep(0.01)
        while not arm.reports_ok and time.monotonic() < deadline:
            time.sleep(0.01)
        reconnected = arm.reports_ok
    print(json.dumps({
        "after_connect": after_connect,
        "after_report_reconnect": socket.getdefaulttimeout(),
        "reconnected": reconnected,
        "root_handlers": len(logging.getLogger().handlers),
        "origin_propagates": logging.getLogger("origin.print").propagate,
    }))
    """
)


def test_the_agent_inherits_no_stdout_socket_timeout_or_log_handlers_from_the_sdk(mock: MockProcess) -> None:
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, mock.ip], capture_output=True, text=True, timeout=60, check=True
    )
    lines = run.stdout.splitlines()
    assert len(lines) == 1, f"the SDK printed to stdout: {run.stdout!r}"
    result = json.loads(lines[0])
    assert result == {
        "after_connect": None,
        "after_report_reconnect": None,
        "reconnected": True,
        "root_handlers": 0,
        "origin_propagates": False,
    }
    assert "[SDK]" not in run.stderr
    assert "ROBOT_IP" not in run.stderr
