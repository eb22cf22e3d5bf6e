"""`owmm adapt` with the operator console on, in a subprocess on the simulated robot: the console is
fed by the robot's taps and the loop's callbacks, its stop control stops the run as SIGTERM does, and
a reward corrected from it is in the trial record before the update that learns from it."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import pytest

from agent.service.exits import exit_for_signal
from agent.trials import TrialStore
from tools.console_client import events, events_when_listening, free_port, post_control

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 180.0  # only so that a child that hangs fails the test instead of hanging the suite
TOKEN = "a-test-token-0123456789"


def test_the_console_follows_the_run_and_its_stop_control_stops_it_as_sigterm_does(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    port = free_port()
    with_console = tmp_path / "console.toml"
    with_console.write_text(
        config.read_text()
        + f'\n[console]\nenabled = true\nbind = "0.0.0.0"\nport = {port}\ntoken = "{TOKEN}"\n'
    )
    notify_name = f"@owmm-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(b"\0" + notify_name[1:].encode())
        notify.settimeout(WAIT_S)
        child = subprocess.Popen(
            [sys.executable, "-m", "agent", "--config", str(with_console), "adapt", "--object", "D1",
             "--iterations", "1", "--rollouts", "3", "--checkpoint", str(checkpoint), "--demos", str(demos),
             "--run-dir", str(tmp_path / "run"), "--reward", "sim"],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "NOTIFY_SOCKET": notify_name},
        )  # fmt: skip
        try:
            while b"READY=1" not in notify.recv(4096):  # the console opens before the robot
                pass
            phases: set[str] = set()
            stopped: dict[str, Any] | None = None
            for state in events(f"http://127.0.0.1:{port}/events?token={TOKEN}", timeout_s=WAIT_S):
                phases.add(state["phase"])
                if stopped is None and state["curve"] and state["start"] and state["final"]:
                    stopped = state  # trial 1 is committed, with its I_s and I_f: stop the robot
                    url = f"http://127.0.0.1:{port}/stop?token={TOKEN}"
                    assert post_control(url, "stop", timeout_s=WAIT_S)[0] == 202
                last = state
            _, err = child.communicate(timeout=WAIT_S)
        finally:
            child.kill()
            child.wait()
    stderr = err.decode(errors="replace")
    assert child.returncode == exit_for_signal(signal.SIGTERM), stderr
    assert "stopped by SIGTERM: motion zeroed and devices closed" in stderr
    assert stopped is not None
    assert stopped["object_id"] == "D1"
    assert stopped["start"]["target"] is not None
    assert stopped["curve"][0]["trial_number"] == 1
    assert len(phases) > 1  # it followed the run (which phases depends on when the page looked)
    assert last["stopped"] is True
    assert last["stop_reason"].startswith("stopped on request")


def test_a_reward_corrected_from_the_console_is_in_the_record_before_the_update_that_learns_from_it(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    port = free_port()
    with_console = tmp_path / "console.toml"
    # with seed 2 the tiny policy's first trial trips (not correctable: its -1 is the safety rule's) and
    # its second does not: the correction goes to the first trial without a trip, before the last
    with_console.write_text(
        config.read_text() + f"\n[adapt]\nseed = 2\n\n[console]\nenabled = true\nport = {port}\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-m", "agent", "--config", str(with_console), "adapt", "--object", "D1",
         "--iterations", "1", "--rollouts", "3", "--checkpoint", str(checkpoint), "--demos", str(demos),
         "--run-dir", str(tmp_path / "run"), "--reward", "sim"],
        cwd=REPO, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    answers: list[tuple[int, dict[str, Any]]] = []
    try:
        for state in events_when_listening(f"http://127.0.0.1:{port}/events", child, timeout_s=WAIT_S):
            open_ = state["correction"]["open"]
            if not answers and open_ is not None and not open_["refusal"] and open_["trial"] < 3:
                flipped = 0 if open_["reward"] == 1 else 1
                fix = {"trial": open_["trial"], "reward": flipped}
                status, body = post_control(
                    f"http://127.0.0.1:{port}/correct", "correct", fix, timeout_s=WAIT_S
                )
                answers.append((status, json.loads(body)))
        _, err = child.communicate(timeout=WAIT_S)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == 0, err.decode(errors="replace")
    assert answers, "no trial was open to correction before the update"
    status, body = answers[0]
    assert (status, body["status"]) in ((200, "applied"), (202, "queued"))
    store = TrialStore.open_existing(tmp_path / "run")
    record = store.load_trial(body["trial"] - 1)
    (correction,) = record.corrections
    assert (correction.corrected, correction.source) == (body["corrected"], "console")
    assert record.reward == body["corrected"]
    (update,) = store.updates()
    assert record.trial_index in update.trial_indices
    assert correction.wall_time_ns < update.wall_time_ns  # the update read the corrected record
