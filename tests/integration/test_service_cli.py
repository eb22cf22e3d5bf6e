"""`owmm adapt` as the service runs it, in a subprocess on the simulated robot: the stop on SIGTERM and
SIGINT, the run lock, sd_notify, and the exit statuses the unit acts on (agent/service/)."""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.service.exits import EXIT_DONE, EXIT_PERMANENT, exit_for_signal
from agent.service.runlock import LOCK_NAME
from agent.trials import TrialStore

pytestmark = [pytest.mark.sim, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
# Only so that a child that hangs fails the test instead of hanging the suite; nothing is timed.
WAIT_S = 180.0


def _adapt_args(tiny: tuple[Path, Path, Path], run_dir: Path, *extra: str) -> list[str]:
    config, demos, checkpoint = tiny
    return ["--config", str(config), "adapt", "--object", "D1", "--iterations", "1", "--rollouts", "3",
            "--checkpoint", str(checkpoint), "--demos", str(demos), "--run-dir", str(run_dir),
            *extra]  # fmt: skip


def _owmm(args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "agent", *args],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
    )


def _lock_is_free(run_dir: Path) -> bool:
    with (run_dir / LOCK_NAME).open("rb") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(f, fcntl.LOCK_UN)
        return True


@pytest.fixture
def notify_socket() -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket in the abstract namespace, as systemd's $NOTIFY_SOCKET is one."""
    name = f"@owmm-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(b"\0" + name[1:].encode())
        yield server, name


def _datagrams_until(server: socket.socket, needle: bytes) -> list[bytes]:
    got: list[bytes] = []
    server.settimeout(WAIT_S)
    while not got or needle not in got[-1]:
        got.append(server.recv(4096))
    return got


def test_sigterm_while_a_trial_moves_drops_it_closes_the_robot_and_a_resume_finishes_the_run(
    tiny: tuple[Path, Path, Path], tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    server, address = notify_socket
    run_dir = tmp_path / "run"
    args = _adapt_args(tiny, run_dir, "--reward", "sim")
    child = _owmm(args, env={"NOTIFY_SOCKET": address})
    _datagrams_until(server, b"STATUS=trial 2 of 3: execute")  # trial 1 is committed, 2 is moving
    child.send_signal(signal.SIGTERM)
    _, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")

    assert child.returncode == exit_for_signal(signal.SIGTERM), stderr
    assert "stopped by SIGTERM: motion zeroed and devices closed" in stderr
    assert "robot closed: base and arm commanded zero, 4 devices closed" in stderr
    assert "Traceback" not in stderr
    store = TrialStore.open_existing(run_dir)
    assert (store.trial_indices(), store.read_state().in_flight_trial) == ([0], 1)
    assert _lock_is_free(run_dir)

    resumed = _owmm([*args, "--resume"])
    _, err = resumed.communicate(timeout=WAIT_S)
    assert resumed.returncode == EXIT_DONE, err.decode(errors="replace")
    state = store.read_state()
    assert (state.trials_done, state.updates_done, state.in_flight_trial) == (3, 1, None)
    assert store.trial_indices() == [0, 1, 2]
    assert any("trial 1 was lost in flight" in note for note in store.load_trial(1).notes)


def test_sigint_while_a_trial_moves_drops_it_and_exits_130(
    tiny: tuple[Path, Path, Path], tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    server, address = notify_socket
    run_dir = tmp_path / "run"
    child = _owmm(_adapt_args(tiny, run_dir, "--reward", "sim"), env={"NOTIFY_SOCKET": address})
    _datagrams_until(server, b"STATUS=trial 1 of 3: execute")
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")

    assert child.returncode == exit_for_signal(signal.SIGINT), stderr
    assert "stopped by SIGINT: motion zeroed and devices closed" in stderr
    assert "Traceback" not in stderr
    store = TrialStore.open_existing(run_dir)
    assert (store.trial_indices(), store.read_state().in_flight_trial) == ([], 0)


def test_a_second_process_on_a_running_run_exits_2_naming_the_holder_and_changes_nothing(
    tiny: tuple[Path, Path, Path], tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    server, address = notify_socket
    run_dir = tmp_path / "run"
    args = _adapt_args(tiny, run_dir, "--reward", "sim")
    first = _owmm(args, env={"NOTIFY_SOCKET": address})
    _datagrams_until(server, b"STATUS=trial 1 of 3: execute")
    first.send_signal(signal.SIGSTOP)  # held mid-trial, lock and all, for as long as the second needs
    try:
        before = (run_dir / "state.json").read_bytes()
        second = _owmm([*args, "--resume"])
        _, err = second.communicate(timeout=WAIT_S)
        stderr = err.decode(errors="replace")
        assert second.returncode == EXIT_PERMANENT, stderr
        assert f"{run_dir} is in use by pid {first.pid} on {socket.gethostname()} since " in stderr
        assert "Traceback" not in stderr
        assert (run_dir / "state.json").read_bytes() == before
    finally:
        first.send_signal(signal.SIGTERM)
        first.send_signal(signal.SIGCONT)
    _, err = first.communicate(timeout=WAIT_S)
    assert first.returncode == exit_for_signal(signal.SIGTERM), err.decode(errors="replace")


def test_the_service_reports_ready_once_the_devices_are_open_then_each_phase_with_a_watchdog_ping(
    tiny: tuple[Path, Path, Path], tmp_path: Path, notify_socket: tuple[socket.socket, str]
) -> None:
    server, address = notify_socket
    child = _owmm(_adapt_args(tiny, tmp_path / "run", "--reward", "sim"), env={"NOTIFY_SOCKET": address})
    got = _datagrams_until(server, b"STATUS=update after trial 3 of 3\n")
    _, err = child.communicate(timeout=WAIT_S)
    assert child.returncode == EXIT_DONE, err.decode(errors="replace")

    assert got[0] == b"READY=1\nSTATUS=devices open; run run\n"
    pings = got[1:]
    assert all(p.endswith(b"\nWATCHDOG=1\n") for p in pings)
    statuses = [p.split(b"\n")[0].removeprefix(b"STATUS=").decode() for p in pings]
    for trial in (1, 2, 3):
        for phase in ("perceive", "execute", "release", "return_to_start", "reward"):
            assert f"trial {trial} of 3: {phase}" in statuses


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--object", "Z9"], "object 'Z9': expected one of"),
        (["--seed", "-1"], "argument --seed: -1: expected a seed in [0, 2**63)"),
        (["--run-dir", "{tmp}/a b"], "its name is the run id"),
        (["--run-dir", "{tmp}/a-file/run"], "Not a directory"),
    ],
    ids=["unknown object", "negative seed", "run-dir name with a space", "run-dir under a file"],
)
def test_a_permanent_error_exits_2_with_one_line_and_no_traceback(
    tiny: tuple[Path, Path, Path], tmp_path: Path, extra: list[str], says: str
) -> None:
    (tmp_path / "a-file").write_text("")
    extra = [word.replace("{tmp}", str(tmp_path)) for word in extra]
    child = _owmm([*_adapt_args(tiny, tmp_path / "run", "--reward", "sim"), *extra])
    _, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")
    assert child.returncode == EXIT_PERMANENT, stderr
    assert says in stderr
    assert "Traceback" not in stderr


def test_a_folder_with_trials_and_no_manifest_is_refused_and_not_adopted(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    # What deleting manifest.json leaves: trials and updates whose run is no longer named.
    run_dir = tmp_path / "run"
    (run_dir / "trials" / "000000").mkdir(parents=True)
    (run_dir / "updates").mkdir()
    (run_dir / "updates" / "000000.json").write_text("{}")
    before = sorted(p.relative_to(run_dir) for p in run_dir.rglob("*"))
    child = _owmm([*_adapt_args(tiny, run_dir, "--reward", "sim"), "--resume"])
    _, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")
    assert child.returncode == EXIT_PERMANENT, stderr
    assert "1 trial folders and 1 update records but no manifest.json: not a run to adopt" in stderr
    after = sorted(p.relative_to(run_dir) for p in run_dir.rglob("*") if p.name != LOCK_NAME)
    assert after == before  # no manifest, no checkpoint, no state written


@pytest.fixture(scope="module")
def finished_run(tiny: tuple[Path, Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 1 x 3 run on D1, made once for the identity tests (which must leave it as it is)."""
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    child = _owmm(_adapt_args(tiny, run_dir, "--reward", "sim"))
    _, err = child.communicate(timeout=WAIT_S)
    assert child.returncode == EXIT_DONE, err.decode(errors="replace")
    return run_dir


def _contents(run_dir: Path) -> dict[str, bytes]:
    """Every file of the run but the lock, which each process that takes it rewrites with its pid."""
    files = (p for p in sorted(run_dir.rglob("*")) if p.is_file() and p.name != LOCK_NAME)
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in files}


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (["--object", "B1"], "object_id 'D1', not 'B1'"),
        (["--rollouts", "4"], "rollouts_per_iteration 3, not 4"),
        (["--seed", "7"], "seed 0, not 7"),
        (["--checkpoint", "{other}"], "BC checkpoint sha256"),
    ],
    ids=["another object", "another budget", "another seed", "another BC checkpoint"],
)
def test_a_resume_that_is_not_the_runs_own_exits_2_and_adopts_nothing(
    tiny: tuple[Path, Path, Path], finished_run: Path, tmp_path: Path, change: list[str], says: str
) -> None:
    other = tmp_path / "other-bc.pt"
    other.write_bytes(tiny[2].read_bytes() + b"\0")  # another file: only its digest is read
    change = [word.replace("{other}", str(other)) for word in change]
    before = _contents(finished_run)
    child = _owmm([*_adapt_args(tiny, finished_run, "--reward", "sim"), "--resume", *change])
    _, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")
    assert child.returncode == EXIT_PERMANENT, stderr
    assert f"{finished_run} holds another run (" in stderr
    assert says in stderr
    assert "Traceback" not in stderr
    assert _contents(finished_run) == before


def test_a_disk_without_room_for_the_run_exits_2_before_the_robot_moves_and_writes_no_trial(
    tiny: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    config, demos, checkpoint = tiny
    # The floor at its ceiling (1e6 MiB, about a terabyte) stands in for a full disk: no test machine's
    # temporary folder has that much free.
    roomy = tmp_path / "roomy.toml"
    roomy.write_text(config.read_text() + "\n[adapt]\nmin_free_disk_mib = 1e6\n")
    run_dir = tmp_path / "run"
    child = _owmm(_adapt_args((roomy, demos, checkpoint), run_dir, "--reward", "sim"))
    out, err = child.communicate(timeout=WAIT_S)
    stderr = err.decode(errors="replace")
    assert child.returncode == EXIT_PERMANENT, stderr
    assert "low disk" in stderr
    assert "min_free_disk_mib = 1e+06" in stderr
    assert "Traceback" not in stderr
    assert "base and arm commanded zero" in stderr  # the robot opened and closed again
    assert b"trial 1 of" not in out  # no trial began
    assert not TrialStore.exists(run_dir) or TrialStore.open_existing(run_dir).trial_indices() == []
