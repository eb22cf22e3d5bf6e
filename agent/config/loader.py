"""Strict conversion of TOML tables into typed, frozen config dataclasses.

Unknown keys, missing required keys and values of the wrong type are `ConfigError`s that name the
dotted key, the value and what was expected. Range checks live in each dataclass's `__post_init__`;
a physical range (`agent.ranges`) is reported under the field's full TOML path.
TOML has no null: an optional setting (`X | None`) is switched off with the string "unset", e.g.
`grad_clip_norm = "unset"` (`owmm config show` prints unset values that way, so its output reads back).
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from agent.errors import ConfigError
from agent.ranges import OutOfRangeError

UNSET = "unset"  # the TOML spelling of None for an optional setting

T = TypeVar("T")


def load_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as err:
        raise ConfigError(f"config file {path} does not exist") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from err
    except UnicodeDecodeError as err:  # TOML is UTF-8; tomllib raises this one outside its own error
        raise ConfigError(f"config file {path} is not valid UTF-8: {err}") from err
    except OSError as err:  # a folder, no permission
        raise ConfigError(f"config file {path} cannot be read: {err}") from err


def from_mapping(cls: type[T], data: Mapping[str, Any], *, key: str = "") -> T:
    """Build dataclass `cls` from `data`, checking every key and value; `key` prefixes error messages."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{key or '<root>'}: expected a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in [{key}]" if key else ""
        expected = ", ".join(sorted(fields))
        name = _join(key, unknown[0])
        raise ConfigError(f"unknown config key {name!r}{where}; expected one of: {expected}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, _join(key, name))
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except OutOfRangeError as err:  # named by its TOML path, e.g. adapt.perturbation.max_x_m
        raise ConfigError(err.message(_join(key, err.name))) from err
    except TypeError as err:  # a required field without a value
        raise ConfigError(f"[{key or '<root>'}]: {err}") from err
    except ValueError as err:  # __post_init__ range checks
        raise ConfigError(f"[{key or '<root>'}]: {err}") from err


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _convert(hint: Any, value: Any, key: str) -> Any:
    origin = get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return from_mapping(hint, value, key=key)
    if origin is Literal:
        if value not in get_args(hint):
            raise ConfigError(f"{key} = {value!r}: expected one of {list(get_args(hint))}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(hint)
        if type(None) in args and (value is None or value == UNSET):
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key} = {value!r}: expected {_describe(hint)}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} = {value!r}: expected a list ({_describe(hint)})")
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key} = {value!r}: expected {len(args)} items")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError as err:
            raise ConfigError(f"{key} = {value!r}: expected one of {[m.value for m in hint]}") from err
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}: expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} = {value!r}: expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r}: expected a string")
        return value
    if hint is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r}: expected a path string")
        return Path(value)
    raise TypeError(f"config type {hint!r} at {key} is not supported by the loader")


def _describe(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def to_mapping(config: Any) -> dict[str, Any]:
    """The inverse of `from_mapping`, for writing a config back out (paths and enums as strings)."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, enum.Enum):
            return v.value
        return v

    result = plain(config)
    assert isinstance(result, dict)
    return result
