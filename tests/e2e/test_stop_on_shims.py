"""SIGTERM while a trial moves the hardware robot (the real drivers on vcan0 and the xArm mock): arm and
base get zeros from the driver, the trial in flight is dropped, and a resume finishes the run.

Runs `tests/e2e/stop_runner.py` in its own process; see there for what stands in for the CLI's
perception, policy and reward. Nothing is timed: the checks are the exit status, what the shims last
received and the run folder.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.service.exits import EXIT_DONE, exit_for_signal
from agent.trials import TrialStore
from firmware_shims.xarm.process import MockProcess
from tests.e2e.shims import RangerEmulatorProcess, wait_until
from tests.e2e.test_hardware_robot import MotionRecorder, _arm_still, _base_still, _is_zero

pytestmark = [pytest.mark.vcan, pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(840)]

REPO = Path(__file__).resolve().parents[2]
WAIT_S = 300.0  # only so that a hang fails the test (a QEMU guest without KVM is slow)


def _runner(run_dir: Path, xarm: MockProcess, log: Path) -> subprocess.Popen[str]:
    # stderr to a file: the runner's INFO log could fill a pipe that nobody reads while it runs
    with log.open("w") as stderr:
        return subprocess.Popen(
            [sys.executable, "-m", "tests.e2e.stop_runner", str(run_dir), xarm.ip],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )


def _wait_for_line(child: subprocess.Popen[str], line: str, log: Path) -> None:
    assert child.stdout is not None
    for got in child.stdout:
        if got.strip() == line:
            return
    raise AssertionError(f"the runner exited {child.wait()} before {line!r}:\n{log.read_text()}")


def _finish(child: subprocess.Popen[str], timeout_s: float) -> int:
    """The child's exit status; killed if it has not exited within `timeout_s`."""
    try:
        child.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        child.communicate()
    return child.returncode


def test_sigterm_mid_trial_zeroes_arm_and_base_drops_the_trial_and_a_resume_finishes(
    tmp_path: Path, ranger: RangerEmulatorProcess, xarm: MockProcess
) -> None:
    run_dir = tmp_path / "run"
    log = tmp_path / "stopped.log"
    frames = MotionRecorder(ranger.channel)
    child = _runner(run_dir, xarm, log)
    try:
        _wait_for_line(child, "OPEN", log)
        _wait_for_line(child, "PHASE execute 0", log)
        wait_until(lambda: ranger.snapshot()["vx"] > 0.05, WAIT_S, "the base to move in the trial")
        moving_since = time.monotonic()
        child.send_signal(signal.SIGTERM)
        status = _finish(child, WAIT_S)
        stderr = log.read_text()

        assert status == exit_for_signal(signal.SIGTERM), stderr
        assert "stopped by SIGTERM" in stderr
        assert "robot closed: base and arm commanded zero, 3 devices closed" in stderr
        assert "Traceback" not in stderr
        sent = frames.since(moving_since)
        assert sent, "no 0x111 at all after the signal"
        assert _is_zero(sent[-1]), sent[-1]  # the driver's own last word, not the base's timeout
        wait_until(lambda: _base_still(ranger), WAIT_S, "the emulated base to stop")
        wait_until(lambda: _arm_still(xarm), WAIT_S, "the mock arm to stop")
        last_arm = xarm.status()["last_command"]
        assert last_arm is not None, "the arm never got a velocity command"
        assert all(v == 0.0 for v in last_arm["speeds"]), last_arm  # the driver's zero on close
    finally:
        if child.poll() is None:
            _finish(child, 0.0)
            print(f"the runner was killed; its log:\n{log.read_text()}")  # shown with the failure
        frames.close()
    store = TrialStore.open_existing(run_dir)
    assert (store.trial_indices(), store.read_state().in_flight_trial) == ([], 0)

    resumed_log = tmp_path / "resumed.log"
    resumed = _runner(run_dir, xarm, resumed_log)
    # With the emulator's counters: a stale-state refusal reads against the emulator's own lateness.
    assert _finish(resumed, 2 * WAIT_S) == EXIT_DONE, (resumed_log.read_text(), ranger.snapshot()["stats"])
    state = store.read_state()
    assert (state.trials_done, state.updates_done, state.in_flight_trial) == (2, 1, None)
    assert any("trial 0 was lost in flight" in note for note in store.load_trial(0).notes)
