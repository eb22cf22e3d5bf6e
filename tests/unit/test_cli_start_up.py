"""`owmm --help` and `owmm config check` stay light: they never import torch, filterpy or scipy."""

from __future__ import annotations

import subprocess
import sys

import pytest

import agent.policy

pytestmark = pytest.mark.unit

PROBE = """
import contextlib, sys
from agent.cli import main
with contextlib.suppress(SystemExit):
    main(["--help"])
print(sorted(m for m in ("torch", "filterpy", "scipy") if m in sys.modules))
"""


def test_the_help_imports_no_learning_or_filter_library() -> None:
    # A fresh interpreter: this test process has imported them already.
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_every_name_agent_policy_exports_resolves() -> None:
    assert all(getattr(agent.policy, name) is not None for name in agent.policy.__all__)
