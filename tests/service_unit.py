"""Reads systemd/owmm-agent.service (and owmm-can0.service) and its EnvironmentFile template the way
systemd does, for the tests."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
UNIT = REPO_ROOT / "systemd" / "owmm-agent.service"
CAN_UNIT = REPO_ROOT / "systemd" / "owmm-can0.service"
ETC_TEMPLATES = REPO_ROOT / "systemd" / "etc" / "owmm"  # installed as /etc/owmm


def unit_section(path: Path, section: str) -> dict[str, str]:
    """`key -> value` of one `[section]`: comments dropped, backslash continuations joined."""
    values: dict[str, str] = {}
    current = ""
    text = re.sub(r"\\\n\s*", " ", path.read_text())
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section:
            key, _, value = line.partition("=")
            values[key.strip()] = value.strip()
    return values


def read_env_file(path: Path) -> dict[str, str]:
    """`KEY=value` lines of a systemd EnvironmentFile (no quoting is used in ours)."""
    lines = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    pairs = (line.split("=", 1) for line in lines)
    return {key.strip(): value.strip() for key, value in pairs}


def exec_start_argv(env: dict[str, str]) -> list[str]:
    """The unit's ExecStart with each `${VAR}` replaced by `env[VAR]` (KeyError if it is not set)."""
    command = unit_section(UNIT, "Service")["ExecStart"]
    return [re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], word) for word in shlex.split(command)]
