"""One controller per device: the drivers' locks (agent.lockfile), held across processes by the kernel."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agent.arm.xarm import XArm, XArmConfig
from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.errors import DeviceConnectionError, LockedError
from agent.lockfile import default_lock_dir, device_lock
from agent.safety import SafetyMonitor

pytestmark = pytest.mark.unit

HOLD = """
import sys, time
from pathlib import Path
from agent.lockfile import device_lock
lock = device_lock(Path(sys.argv[1]), sys.argv[2], sys.argv[3]).open()
print("held", flush=True)
time.sleep(600)
"""


def _holder(lock_dir: Path, kind: str, address: str) -> subprocess.Popen[str]:
    child = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(lock_dir), kind, address], stdout=subprocess.PIPE, text=True
    )
    assert child.stdout is not None
    assert child.stdout.readline().strip() == "held"
    return child


def test_a_second_process_is_refused_naming_the_holder_until_the_holder_is_killed(tmp_path: Path) -> None:
    child = _holder(tmp_path, "can", "can0")
    try:
        with pytest.raises(LockedError) as refused:
            device_lock(tmp_path, "can", "can0").open()
        assert f"can device can0 is in use by pid {child.pid}" in str(refused.value)
        device_lock(tmp_path, "can", "can1").open().close()  # another device is free
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    device_lock(tmp_path, "can", "can0").open().close()  # the kernel dropped it with the holder


def test_the_default_lock_folder_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OWMM_LOCK_DIR", "/somewhere/locks")
    assert default_lock_dir() == Path("/somewhere/locks")
    assert RangerConfig().lock_dir == Path("/somewhere/locks")
    monkeypatch.delenv("OWMM_LOCK_DIR")
    assert XArmConfig().lock_dir == Path("/run/lock")


def test_an_address_becomes_a_plain_file_name(tmp_path: Path) -> None:
    assert device_lock(tmp_path, "xarm", "10.0.0.5").path.name == "owmm-xarm-10.0.0.5.lock"
    assert device_lock(tmp_path, "can", "../etc/x").path.parent == tmp_path


def test_the_base_driver_is_refused_before_it_touches_a_bus_another_controller_holds(tmp_path: Path) -> None:
    opened: list[object] = []

    def bus() -> object:
        opened.append(True)
        raise AssertionError("the bus was opened")

    config = RangerConfig(interface="socketcan", channel="can0", lock_dir=tmp_path)
    with (
        device_lock(tmp_path, "can", "can0").open(),
        pytest.raises(LockedError, match="can device can0 is in use by pid"),
    ):
        RangerBase(config, bus_factory=bus).open()
    assert not opened


def test_a_base_that_fails_to_open_lets_its_lock_go_and_a_listener_takes_none(tmp_path: Path) -> None:
    def no_bus() -> object:
        raise OSError(19, "No such device")

    config = RangerConfig(interface="socketcan", channel="can0", lock_dir=tmp_path)
    with pytest.raises(DeviceConnectionError):
        RangerBase(config, bus_factory=no_bus).open()
    with device_lock(tmp_path, "can", "can0").open():  # free again
        listener = RangerConfig(interface="socketcan", channel="can0", lock_dir=tmp_path, take_control=False)
        with pytest.raises(DeviceConnectionError):  # the bus, not the lock: listening needs none
            RangerBase(listener, bus_factory=no_bus).open()


def test_the_arm_driver_is_refused_while_another_process_holds_the_arm(tmp_path: Path) -> None:
    child = _holder(tmp_path, "xarm", "10.0.0.5")
    try:
        arm = XArm(XArmConfig(ip="10.0.0.5", lock_dir=tmp_path), safety=SafetyMonitor([50.0] * 6))
        with pytest.raises(LockedError, match=f"xarm device 10.0.0.5 is in use by pid {child.pid}"):
            arm.open()
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()


def test_a_shell_drive_of_a_base_the_service_holds_exits_2_and_names_the_holder(tmp_path: Path) -> None:
    child = _holder(tmp_path, "can", "can0")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "agent", "base", "drive", "--vx", "0.1", "--seconds", "1"],
            check=False,
            capture_output=True,
            text=True,
            env={**os.environ, "OWMM_LOCK_DIR": str(tmp_path)},
            timeout=120,
        )
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    assert done.returncode == 2, done.stderr
    assert f"can device can0 is in use by pid {child.pid}" in done.stderr
    assert "Traceback" not in done.stderr
