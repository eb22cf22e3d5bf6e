"""systemd/owmm-agent.service: its command line is one `owmm` accepts, with the shipped /etc templates."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from agent.cli import EXIT_BAD_INPUT, build_parser
from agent.cli.learn_cmd import run_adapt
from agent.config import load_config
from agent.hardware import load_hardware_config
from agent.odometry.return_to_start import ResetConfig
from agent.service.exits import exit_for_signal
from agent.service.stop import STOP_DEADLINE_S, STOP_SIGNALS
from tests.service_unit import CAN_UNIT, ETC_TEMPLATES, UNIT, exec_start_argv, read_env_file, unit_section

pytestmark = pytest.mark.unit


def test_the_service_command_parses_as_a_resumable_adapt_run_with_every_path_it_needs() -> None:
    service = unit_section(UNIT, "Service")
    assert service["EnvironmentFile"] == "/etc/owmm/agent.env"
    argv = exec_start_argv(read_env_file(ETC_TEMPLATES / "agent.env"))
    assert argv[0] == "/opt/owmm/.venv/bin/owmm"
    args = build_parser().parse_args(argv[1:])
    assert args.func is run_adapt
    assert args.resume
    assert args.object == "lab-door-1"
    assert args.run_dir == Path("/var/lib/owmm/runs/lab-door-1")
    assert None not in (args.checkpoint, args.demos, args.hardware_config)


def test_the_files_the_service_reads_from_etc_are_the_shipped_templates() -> None:
    args = build_parser().parse_args(exec_start_argv(read_env_file(ETC_TEMPLATES / "agent.env"))[1:])
    for path in (args.config, args.hardware_config, Path(unit_section(UNIT, "Service")["EnvironmentFile"])):
        assert path.parent == Path("/etc/owmm")
        assert (ETC_TEMPLATES / path.name).is_file()


def test_the_shipped_templates_load_and_name_the_real_robot() -> None:
    config = load_config(ETC_TEMPLATES / "agent.toml")
    assert config.robot.backend == "hardware"
    assert (config.reward.kind, config.grasp.source) == ("button", "perception")
    hardware = load_hardware_config(ETC_TEMPLATES / "hardware.toml")
    assert (hardware.base.interface, hardware.base.channel) == ("socketcan", "can0")
    assert (hardware.camera.backend, hardware.visual_odometry.backend) == ("realsense", "t265")


def test_a_wrong_config_is_not_restarted_in_a_loop() -> None:
    # ConfigError and DataError exit 2; a restart would only fail again every RestartSec.
    service = unit_section(UNIT, "Service")
    assert service["Restart"] == "on-failure"
    assert service["RestartPreventExitStatus"] == str(EXIT_BAD_INPUT)


def _exposure(unit: Path) -> float:
    """`systemd-analyze security --offline=yes` of `unit`: its overall exposure (0 safe .. 10 unsafe)."""
    done = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    found = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", done.stdout + done.stderr)
    assert found, done.stdout + done.stderr
    return float(found.group(1))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
@pytest.mark.parametrize("unit", [UNIT, CAN_UNIT], ids=lambda p: p.name)
def test_the_units_sandbox_keeps_their_exposure_at_4_or_less(unit: Path) -> None:
    assert _exposure(unit) <= 4.0


def test_the_agent_unit_gets_ready_from_the_agent_and_watches_its_loop() -> None:
    service = unit_section(UNIT, "Service")
    assert (service["Type"], service["NotifyAccess"]) == ("notify", "main")
    # The loop's longest phase between two pings is a return to the start pose (90 s an attempt).
    assert int(service["WatchdogSec"]) > ResetConfig().time_limit_s


def test_a_stop_by_the_unit_is_a_clean_exit_inside_its_stop_timeout() -> None:
    service = unit_section(UNIT, "Service")
    assert service["KillSignal"] in {s.name for s in STOP_SIGNALS}
    clean = {int(word) for word in service["SuccessExitStatus"].split()}
    assert clean == {exit_for_signal(s) for s in STOP_SIGNALS}
    assert int(service["TimeoutStopSec"]) > STOP_DEADLINE_S


def test_the_agent_unit_may_open_only_the_sockets_the_robot_uses_and_write_only_its_state() -> None:
    service = unit_section(UNIT, "Service")
    assert set(service["RestrictAddressFamilies"].split()) == {"AF_CAN", "AF_INET", "AF_UNIX", "AF_NETLINK"}
    assert (service["ProtectSystem"], service["StateDirectory"]) == ("strict", "owmm")
    assert service["CapabilityBoundingSet"] == ""
    argv = exec_start_argv(read_env_file(ETC_TEMPLATES / "agent.env"))
    args = build_parser().parse_args(argv[1:])
    assert Path("/var/lib/owmm") in args.run_dir.parents  # the StateDirectory, writable under ProtectSystem
    for read in (args.checkpoint, args.demos):  # not under /home, which ProtectHome hides
        assert Path("/var/lib/owmm") in read.parents
