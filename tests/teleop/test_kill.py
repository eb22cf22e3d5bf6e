"""`owmm demos record` killed with SIGKILL in the middle of a demonstration leaves a valid demo folder:
the demonstration saved before it, whole, and nothing of the one in progress."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.episodes import SUFFIX, load_episodes
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import Command, events_for
from agent.teleop.input import encode_events
from agent.teleop.session import ATTEMPTS
from harness.teleop import commands_for, expert_demo_action

pytestmark = [pytest.mark.sim, pytest.mark.slow, pytest.mark.timeout(240)]

REPO = Path(__file__).resolve().parents[2]


def _await_line(proc: subprocess.Popen[str], wanted: str, seen: list[str], timeout_s: float = 180.0) -> None:
    """Read the recorder's prompts until one starts with `wanted` (the process is then blocked on input)."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 1.0)
        if not ready:
            assert proc.poll() is None, f"the recorder exited ({proc.returncode}): {seen[-5:]}"
            continue
        line = proc.stdout.readline()
        assert line, f"the recorder closed its output: {seen[-5:]}"
        seen.append(line.rstrip())
        if line.startswith(wanted):
            return
    raise AssertionError(f"no line starting {wanted!r} within {timeout_s} s: {seen[-5:]}")


def test_kill_9_mid_demonstration_leaves_the_demo_folder_valid(tmp_path: Path) -> None:
    fifo, out = tmp_path / "gamepad.fifo", tmp_path / "demos"
    os.mkfifo(fifo)
    demo = commands_for(expert_demo_action("train-C1", 0), TeleopConfig())
    previews = [k for k, c in enumerate(demo) if c is Command.PREVIEW]
    # demo 1 whole; demo 2 up to the preview of its first primitive (then the operator "thinks")
    presses = demo + demo[: previews[2] + 1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agent",
            "demos",
            "record",
            "--object",
            "train-C1",
            "--out",
            str(out),
            "--events",
            str(fifo),
            "--count",
            "2",
            "--operator",
            "kill-test",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    seen: list[str] = []
    try:
        with open(fifo, "w", encoding="utf-8") as gamepad:  # opens once the recorder reads it
            gamepad.write(encode_events(events_for(presses)))
            gamepad.flush()
            _await_line(proc, "demo 2 on", seen)
            _await_line(proc, "preview: step 1", seen)
            _await_line(proc, "accept:", seen)  # step 1 of demo 2 has moved the door; the hook holds it
            proc.send_signal(signal.SIGKILL)
            assert proc.wait(30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
        assert proc.stdout is not None
        proc.stdout.close()
    assert any(line.startswith("demo 1: saved") for line in seen), seen
    # Every episode file loads; there is exactly the one of demo 1; nothing half-written has the suffix.
    (episode,) = load_episodes(out)
    assert (episode.operator, episode.object_id, episode.source) == ("kill-test", "train-C1", "teleop")
    assert [p.name for p in out.iterdir() if p.name.endswith(SUFFIX)] == ["train-C1-teleop-000" + SUFFIX]
    records = [json.loads(p.read_text()) for p in (out / ATTEMPTS).glob("*.json")]
    assert [r["outcome"] for r in records] == ["saved"]
