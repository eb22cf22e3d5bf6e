"""Physical ranges of the config (issue 20): the real CLI refuses each out-of-range value, NaN or inf
with exit 2 and a message naming the key, the value and the range; every shipped config passes."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agent.base.interface import BaseLimits
from agent.config import AgentConfig, load_config
from agent.config.ranges_doc import ranged_keys, render
from agent.errors import ConfigError
from agent.hardware import HardwareConfig, load_hardware_config
from agent.loop.config import PerturbationConfig
from agent.primitives.config import PrimitiveConfig
from agent.ranges import OutOfRangeError, range_of

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]
EXIT_PERMANENT = 2


def _owmm(*args: str) -> subprocess.CompletedProcess[str]:
    # cwd=REPO: `python -m agent` imports this checkout. The timeout only keeps a hang from hanging CI.
    return subprocess.run(
        [sys.executable, "-m", "agent", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        check=False,
    )


def _refused(result: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert result.returncode == EXIT_PERMANENT, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in result.stderr


@pytest.mark.parametrize(
    ("toml", "key", "value", "bounds"),
    [
        ("[trainer]\nonline_learning_rate = 1e30\n", "trainer.online_learning_rate", "1e+30", "(0, 0.1]"),
        ("[primitives]\ngrasp_offset_scale = [nan, 0.08, 0.04]\n", "primitives.grasp_offset_scale[0]",
         "nan", "[0, 0.2] m"),
        ("[primitives]\ngrasp_offset_scale = [0.03, inf, 0.04]\n", "primitives.grasp_offset_scale[1]",
         "inf", "[0, 0.2] m"),
        ("[adapt.perturbation]\nmax_x_m = 50.0\n", "adapt.perturbation.max_x_m", "50.0", "[0, 0.3] m"),
        ("[primitives]\nopen_max_speed = 30.0\n", "primitives.open_max_speed", "30.0", "(0, 1.5] m/s"),
    ],
)  # fmt: skip
def test_config_check_refuses_an_agent_value_outside_its_range(
    tmp_path: Path, toml: str, key: str, value: str, bounds: str
) -> None:
    path = tmp_path / "agent.toml"
    path.write_text(toml)
    _refused(_owmm("--config", str(path), "config", "check"), f"{key} = {value}: expected {bounds}")


@pytest.mark.parametrize(
    ("toml", "key", "value", "bounds"),
    [
        ("[base]\nhold_time = 3600.0\n", "base.hold_time", "3600.0", "(0, 1] s"),
        ("[arm.limits]\nmax_command_duration = 3600.0\n", "arm.limits.max_command_duration", "3600.0",
         "(0, 1] s"),
        ("[base.limits]\nmax_linear_speed = 30.0\n", "base.limits.max_linear_speed", "30.0", "(0, 1.5] m/s"),
        ("[arm.limits]\nmax_linear_speed = 30.0\n", "arm.limits.max_linear_speed", "30.0", "(0, 1] m/s"),
    ],
)  # fmt: skip
def test_config_check_refuses_a_hardware_value_outside_its_range(
    tmp_path: Path, toml: str, key: str, value: str, bounds: str
) -> None:
    path = tmp_path / "hardware.toml"
    path.write_text(toml)
    result = _owmm("config", "check", "--hardware-config", str(path))
    _refused(result, f"{key} = {value}: expected {bounds}")


def test_every_command_refuses_an_out_of_range_config_at_load(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text("[trainer]\nonline_learning_rate = 1e30\n")
    # `trials list` reads nothing of the config, and still refuses it before it runs.
    result = _owmm("--config", str(path), "trials", "list", str(tmp_path / "no-run"))
    _refused(result, "trainer.online_learning_rate = 1e+30")


def test_adapt_refuses_an_out_of_range_hardware_file_before_it_writes_the_run_folder(tmp_path: Path) -> None:
    agent_toml = tmp_path / "agent.toml"
    agent_toml.write_text('[robot]\nbackend = "hardware"\n')
    hardware = tmp_path / "hardware.toml"
    hardware.write_text("[base]\nhold_time = 3600.0\n")
    run_dir = tmp_path / "run"
    result = _owmm("--config", str(agent_toml), "adapt", "--object", "D1", "--run-dir", str(run_dir),
                   "--checkpoint", str(tmp_path / "bc.pt"), "--hardware-config", str(hardware))  # fmt: skip
    _refused(result, "base.hold_time = 3600.0: expected (0, 1] s")
    assert not run_dir.exists()


def test_a_config_file_of_invalid_utf8_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_bytes(b'[robot]\nbackend = "\xff\xfe"\n')
    _refused(_owmm("--config", str(path), "config", "check"), "not valid UTF-8")


def test_base_drive_refuses_a_speed_above_the_ranger_ceiling_before_sending() -> None:
    # No CAN bus is needed: the flags are refused before the driver is made.
    _refused(
        _owmm("base", "drive", "--vx", "20", "--max-speed", "20", "--seconds", "2", "--interface", "virtual"),
        "--vx: 20.0: expected [-1.5, 1.5] m/s",
    )


def test_base_drive_refuses_a_max_speed_above_the_ranger_ceiling() -> None:
    _refused(
        _owmm("base", "drive", "--max-speed", "20", "--seconds", "2", "--interface", "virtual"),
        "--max-speed: 20.0: expected (0, 1.5] m/s",
    )


EXPERIMENTS = sorted(p.relative_to(REPO) for p in (REPO / "harness" / "experiments").glob("*.toml"))
SHIPPED_AGENT = [*EXPERIMENTS, Path("systemd/etc/owmm/agent.toml")]
SHIPPED_HARDWARE = [Path("systemd/etc/owmm/hardware.toml"), Path("tests/e2e/hardware_shims.toml")]


@pytest.mark.parametrize("path", SHIPPED_AGENT, ids=str)
def test_a_shipped_agent_config_is_within_every_range(path: Path) -> None:
    load_config(REPO / path)


@pytest.mark.parametrize("path", SHIPPED_HARDWARE, ids=str)
def test_a_shipped_hardware_config_is_within_every_range(path: Path) -> None:
    load_hardware_config(REPO / path)


def test_the_shipped_configs_pass_config_check_in_the_cli() -> None:
    for agent_toml in SHIPPED_AGENT:
        for hardware in SHIPPED_HARDWARE:
            result = _owmm("--config", str(agent_toml), "config", "check", "--hardware-config", str(hardware))
            assert result.returncode == 0, result.stderr


def test_every_default_is_within_its_own_range() -> None:
    keys = [*ranged_keys(AgentConfig), *ranged_keys(HardwareConfig)]
    assert len(keys) > 80  # the walk reaches the nested tables
    for key, default, bounds in keys:
        for item in default if isinstance(default, tuple) else [default]:
            assert item is None or bounds.contains(float(item)), key


def test_a_range_refuses_nan_and_inf_at_direct_construction() -> None:
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(OutOfRangeError, match="max_x_m"):
            PerturbationConfig(max_x_m=bad)
    with pytest.raises(OutOfRangeError, match=r"grasp_offset_scale\[2\]"):
        PrimitiveConfig(grasp_offset_scale=(0.0, 0.0, math.nan))


def test_the_ceiling_itself_is_allowed_and_just_above_it_is_not() -> None:
    ceiling = range_of(BaseLimits, "max_linear_speed").high
    assert BaseLimits(max_linear_speed=ceiling).max_linear_speed == ceiling
    with pytest.raises(OutOfRangeError):
        BaseLimits(max_linear_speed=math.nextafter(ceiling, math.inf))


def test_a_range_error_from_a_file_names_the_toml_path(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text("[odometry.reset]\nmax_linear_speed = 2.0\n")
    with pytest.raises(
        ConfigError, match=r"odometry\.reset\.max_linear_speed = 2\.0: expected \(0, 1\.5\] m/s"
    ):
        load_config(path)


def test_the_ranges_document_is_current() -> None:
    doc = REPO / "docs" / "config-ranges.md"
    assert doc.read_text() == render(), (
        "regenerate: python -m agent.config.ranges_doc > docs/config-ranges.md"
    )
