"""A reader that stops early (`owmm trials list RUN | head`) ends the command quietly, not in a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.unit

# `config show` prints the whole embedded config (5 kB); argparse's own --help ignores a broken pipe
PROBE = "import sys; from agent.cli import main; sys.exit(main(['config', 'show']))"


def test_a_closed_stdout_ends_the_command_without_a_traceback() -> None:
    process = subprocess.Popen([sys.executable, "-c", PROBE], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert process.stdout is not None
    process.stdout.close()  # before the interpreter has started: its first write meets a broken pipe
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 1
    assert b"Traceback" not in stderr
    assert b"BrokenPipeError" not in stderr
