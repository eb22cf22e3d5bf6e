"""systemd/owmm-agent.service: its command line is one `owmm` accepts, with the shipped /etc templates."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.cli import EXIT_BAD_INPUT, build_parser
from agent.cli.learn_cmd import run_adapt
from agent.config import load_config
from agent.hardware import load_hardware_config
from tests.service_unit import ETC_TEMPLATES, UNIT, exec_start_argv, read_env_file, unit_section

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
