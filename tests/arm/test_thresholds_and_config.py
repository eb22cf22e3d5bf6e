"""Stored current thresholds, their derivation tool, and the driver's config and unit conversions."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agent.arm.thresholds import (
    DEFAULT_PATH,
    SCHEMA_VERSION,
    CurrentThresholds,
    load_thresholds,
    thresholds_toml,
)
from agent.arm.xarm import XArmConfig, rpy_to_quaternion, twist_to_wire
from agent.errors import ConfigError, DataError
from agent.safety import SafetyMonitor
from agent.types import Twist3D
from calibration import currents

pytestmark = pytest.mark.unit


def test_the_stored_thresholds_file_loads_with_six_positive_values() -> None:
    stored = load_thresholds(DEFAULT_PATH)
    assert stored.schema_version == SCHEMA_VERSION
    assert len(stored.thresholds_a) == 6
    assert all(t > 0 for t in stored.thresholds_a)


def test_the_stored_thresholds_say_they_are_placeholders_and_measured_ones_do_not() -> None:
    assert load_thresholds(DEFAULT_PATH).is_placeholder
    measured = load_thresholds(Path(__file__).resolve().parents[1] / "e2e" / "current_thresholds.toml")
    assert not measured.is_placeholder


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "t.toml"
    path.write_text(text)
    return path


GOOD = 'schema_version = 1\narm = "xarm6"\nthresholds_a = [1, 2, 3, 4, 5, 6]\nmargin = 1.5\nsource = "x"\n'


def test_a_negative_threshold_is_a_config_error_naming_the_joint(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"thresholds_a\[2\] \(joint 3\)"):
        load_thresholds(_write(tmp_path, GOOD.replace("3, 4", "-3, 4")))


def test_a_wrong_joint_count_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="expected 6"):
        load_thresholds(_write(tmp_path, GOOD.replace(", 6]", "]")))


def test_an_unknown_schema_version_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="schema_version"):
        load_thresholds(_write(tmp_path, GOOD.replace("schema_version = 1", "schema_version = 2")))


def test_an_unknown_key_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="threshold_a"):
        load_thresholds(_write(tmp_path, GOOD + "threshold_a = 1\n"))


def test_thresholds_toml_round_trips_through_the_loader(tmp_path: Path) -> None:
    original = CurrentThresholds(
        schema_version=1, arm="xarm6", thresholds_a=(1.0, 2.5, 3.0, 0.5, 0.5, 0.75), margin=1.5, source="log"
    )
    assert load_thresholds(_write(tmp_path, thresholds_toml(original, "a comment"))) == original


def test_derived_threshold_is_margin_times_peak_abs_current_with_a_floor() -> None:
    samples = [(0.1, -2.0, 1.0, 0.0, 0.0, 0.0), (0.2, 1.0, -1.5, 0.0, 0.0, 0.0)]
    assert currents.derive_thresholds(samples, margin=2.0, floor_a=0.5) == (0.5, 4.0, 3.0, 0.5, 0.5, 0.5)


def test_the_derivation_tool_writes_a_loadable_file(tmp_path: Path) -> None:
    log = tmp_path / "log.csv"
    log.write_text("stamp_ns,j1,j2,j3,j4,j5,j6\n1,0.1,1.0,0.5,0.1,0.2,0.1\n2,0.1,-2.0,0.5,0.1,0.2,0.1\n")
    out = tmp_path / "thresholds.toml"
    assert currents.main([str(log), "--margin", "1.5", "--floor-a", "0.5", "--out", str(out)]) == 0
    assert load_thresholds(out).thresholds_a == (0.5, 3.0, 0.75, 0.5, 0.5, 0.5)


def test_a_log_with_a_bad_value_is_a_data_error_naming_the_line(tmp_path: Path) -> None:
    log = tmp_path / "log.csv"
    log.write_text("stamp_ns,j1,j2,j3,j4,j5,j6\n1,0.1,nan,0.5,0.1,0.2,0.1\n")
    with pytest.raises(DataError, match=":2:"):
        currents.read_log(log)


def test_config_rejects_a_hostname_the_sdk_would_treat_as_a_serial_port() -> None:
    with pytest.raises(ValueError, match="IPv4"):
        XArmConfig(ip="xarm.local")


def test_config_rejects_collision_detection_off() -> None:
    with pytest.raises(ValueError, match="collision_sensitivity"):
        XArmConfig(collision_sensitivity=0)


def test_twist_to_wire_converts_linear_to_mm_s_and_keeps_rad_s() -> None:
    assert twist_to_wire(Twist3D(0.1, -0.02, 0.0, 0.5, 0.0, -0.25)) == pytest.approx(
        [100.0, -20.0, 0.0, 0.5, 0.0, -0.25]
    )


def test_rpy_to_quaternion_of_a_pure_yaw() -> None:
    assert rpy_to_quaternion(0.0, 0.0, math.pi / 2) == pytest.approx(
        (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf, 0.0])
def test_a_safety_monitor_refuses_a_threshold_it_could_never_trip_on(bad: float) -> None:
    with pytest.raises(ValueError, match="positive and finite"):
        SafetyMonitor([1.0, bad, 1.0, 1.0, 1.0, 1.0])


def test_config_rejects_a_report_timeout_shorter_than_the_report_period() -> None:
    # The 5 Hz rich report with the 0.1 s default would read every gap between frames as a report loss.
    with pytest.raises(ValueError, match="report_timeout_s"):
        XArmConfig(report_type="rich")
    assert XArmConfig(report_type="rich", report_timeout_s=0.5).report_timeout_s == 0.5


def test_config_rejects_a_link_timeout_shorter_than_the_report_timeout() -> None:
    # Reports gone past the link bound drop the SDK instance; that must never come before the stop.
    with pytest.raises(ValueError, match="report_link_timeout_s"):
        XArmConfig(report_timeout_s=0.5, report_link_timeout_s=0.2)
