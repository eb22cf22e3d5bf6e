"""The config loader names the key, the value and what was expected."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from agent.config import AgentConfig, from_mapping, load_config
from agent.errors import ConfigError

pytestmark = pytest.mark.unit


@dataclass(frozen=True, kw_only=True)
class _Inner:
    rate_hz: float = 50.0
    mode: Literal["a", "b"] = "a"
    gains: tuple[float, ...] = (1.0,)

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz = {self.rate_hz}: expected > 0")


@dataclass(frozen=True, kw_only=True)
class _Outer:
    name: str = "x"
    inner: _Inner = field(default_factory=_Inner)


def test_misspelt_key_names_the_key(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text('[robot]\nbackedn = "sim"\n')
    with pytest.raises(
        ConfigError, match=r"unknown config key 'robot\.backedn'.*expected one of: backend, seed"
    ):
        load_config(path)


def test_wrong_type_names_key_value_and_expectation() -> None:
    with pytest.raises(ConfigError, match=r"inner\.rate_hz = 'fast': expected a number"):
        from_mapping(_Outer, {"inner": {"rate_hz": "fast"}})


def test_literal_choice_is_enforced() -> None:
    with pytest.raises(ConfigError, match=r"inner\.mode = 'c': expected one of \['a', 'b'\]"):
        from_mapping(_Outer, {"inner": {"mode": "c"}})


def test_range_check_in_post_init_becomes_config_error() -> None:
    with pytest.raises(ConfigError, match=r"\[inner\]: rate_hz = -1.0: expected > 0"):
        from_mapping(_Outer, {"inner": {"rate_hz": -1}})


def test_bool_is_not_accepted_as_a_number() -> None:
    with pytest.raises(ConfigError, match="expected a number"):
        from_mapping(_Outer, {"inner": {"rate_hz": True}})


def test_valid_file_loads_typed_values(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text('[robot]\nbackend = "hardware"\nseed = 7\n')
    config = load_config(path)
    assert config.robot.backend == "hardware"
    assert config.robot.seed == 7
    assert from_mapping(_Outer, {"inner": {"gains": [1, 2]}}).inner.gains == (1.0, 2.0)


def test_no_file_gives_the_simulated_robot() -> None:
    assert load_config(None) == AgentConfig()
    assert AgentConfig().robot.backend == "sim"


def test_invalid_toml_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text("[robot\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)


def test_unset_switches_off_an_optional_setting_whose_default_is_on(tmp_path: Path) -> None:
    path = tmp_path / "agent.toml"
    path.write_text('[trainer]\ngrad_clip_norm = "unset"\nonline_clip_low = "unset"\n')
    config = load_config(path)
    assert (config.trainer.grad_clip_norm, config.trainer.online_clip_low) == (None, None)
    assert AgentConfig().trainer.grad_clip_norm == 1.0  # the default it switched off


def test_unset_is_refused_where_a_value_is_required() -> None:
    with pytest.raises(ConfigError, match=r"inner\.rate_hz = 'unset': expected a number"):
        from_mapping(_Outer, {"inner": {"rate_hz": "unset"}})


def test_config_show_reads_back_as_the_same_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from agent.cli import main

    path = tmp_path / "agent.toml"
    path.write_text('[trainer]\nonline_clip_high = "unset"\n')
    assert main(["--config", str(path), "config", "show"]) == 0
    shown = tmp_path / "shown.toml"
    shown.write_text(capsys.readouterr().out)
    assert load_config(shown) == load_config(path)  # None values included, defaults or not
