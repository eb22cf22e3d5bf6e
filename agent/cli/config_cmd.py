"""`owmm config check|show`: validate a config file (and a hardware file), or print the effective config.

Both files are checked as every command loads them: unknown keys, types, and each number's physical
range (docs/config-ranges.md); a `ConfigError` names the key, the value and the range (exit 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agent.config import load_config, to_mapping
from agent.config.loader import UNSET


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("config", help="validate or show the agent config")
    parser.add_argument("action", choices=["check", "show"])
    parser.add_argument(
        "--hardware-config", type=Path, help="also check this hardware TOML file (the drivers' settings)"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.hardware_config is not None:
        from agent.hardware import load_hardware_config  # noqa: PLC0415 (the drivers only when asked)

        load_hardware_config(args.hardware_config)
    if args.action == "check":
        print(f"config OK: {args.config or '<defaults: simulated robot>'}")
        if args.hardware_config is not None:
            print(f"hardware config OK: {args.hardware_config}")
        return 0
    print(_to_toml(to_mapping(config)))
    return 0


def _to_toml(data: dict[str, Any], prefix: str = "") -> str:
    # TOML has no null: an unset optional value is written as the loader's "unset", so it reads back.
    scalars = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    tables = [_to_toml(v, f"{prefix}{k}.") for k, v in data.items() if isinstance(v, dict)]
    head = f"[{prefix[:-1]}]\n" if prefix and scalars else ""
    return "\n".join(filter(None, [head + "\n".join(scalars), *tables]))


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if v is None:
        return f'"{UNSET}"'
    return repr(v)
