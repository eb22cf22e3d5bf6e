"""agent/service: exit statuses, the stop on a signal, the run lock and the notify protocol."""

from __future__ import annotations

import errno
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.errors import ConfigError, DataError, DeviceConnectionError, LockedError, SafetyTripError
from agent.loop import ConsecutiveFailuresError
from agent.service.exits import EXIT_PERMANENT, EXIT_RETRY, exit_for_signal, exit_status
from agent.service.notify import Notifier, notify_payload, socket_address
from agent.service.runlock import LOCK_NAME, RunLock
from agent.service.stop import StopRequested, stop_on_signals
from agent.stop_signal import reraise_swallowed_stop, stop_raised_count

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]


# ---- exit statuses


@pytest.mark.parametrize(
    ("error", "status"),
    [
        (ConfigError("wrong value"), EXIT_PERMANENT),
        (DataError("damaged file"), EXIT_PERMANENT),
        (LockedError("held by pid 1"), EXIT_PERMANENT),
        (ConsecutiveFailuresError("consecutive failed trials: 3 in a row"), EXIT_PERMANENT),
        (OSError(errno.ENOSPC, "No space left on device"), EXIT_PERMANENT),
        (PermissionError(errno.EACCES, "Permission denied"), EXIT_PERMANENT),
        (OSError(errno.EROFS, "Read-only file system"), EXIT_PERMANENT),
        (DeviceConnectionError("no CAN"), EXIT_RETRY),
        (SafetyTripError("current over threshold"), EXIT_RETRY),
        (OSError(errno.ENETDOWN, "Network is down"), EXIT_RETRY),
        (RuntimeError("a bug"), None),
    ],
)
def test_each_expected_error_has_the_status_the_unit_acts_on(
    error: BaseException, status: int | None
) -> None:
    assert exit_status(error) == status


def test_a_stop_by_signal_exits_with_the_shells_status() -> None:
    assert (exit_for_signal(signal.SIGINT), exit_for_signal(signal.SIGTERM)) == (130, 143)


# ---- the stop


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_raises_stop_requested_and_the_old_handler_comes_back(signum: int) -> None:
    before = signal.getsignal(signum)
    with pytest.raises(StopRequested) as stopped, stop_on_signals():  # noqa: PT012 (the handler raises)
        os.kill(os.getpid(), signum)
        signal.pause()  # the handler raises before this returns; only reached if it did not
    assert stopped.value.exit_status == exit_for_signal(signum)
    assert signal.getsignal(signum) is before


def test_a_stop_a_vendor_sdk_swallowed_is_raised_again_where_its_call_returns() -> None:
    # The xArm SDK waits for a reply on a queue under a bare `except:` (xarm/core/comm/base.py, read):
    # a SIGTERM landing there raised StopRequested inside the wait and was lost (the e2e stop test's
    # run then went on to its end). The driver takes the count before the call and raises it again.
    def sdk_read() -> int:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            queue.Queue().get(timeout=5.0)  # the handler raises here
        except:  # noqa: E722 (the vendor's, on purpose)
            return -1
        return 0

    with pytest.raises(StopRequested), stop_on_signals():  # noqa: PT012 (the swallowing is the test)
        before = stop_raised_count()
        assert sdk_read() == -1  # swallowed
        reraise_swallowed_stop(before)
    # A call after the stop (the close zeroing the arm) raises nothing again.
    count = stop_raised_count()
    reraise_swallowed_stop(count)


def test_a_second_signal_does_not_cut_the_unwinding_short() -> None:
    closed = []
    with pytest.raises(StopRequested), stop_on_signals():  # noqa: PT012 (the unwinding is the test)
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            signal.pause()
        finally:
            os.kill(os.getpid(), signal.SIGINT)  # ignored: this finally block runs to its end
            closed.append("devices")
    assert closed == ["devices"]


def test_an_unwinding_that_hangs_is_ended_at_the_deadline_with_the_stop_status() -> None:
    program = (
        "import os, signal, time\n"
        "from agent.service.stop import StopRequested, stop_on_signals\n"
        "with stop_on_signals(deadline_s=0.5):\n"
        "    try:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        signal.pause()\n"
        "    except StopRequested:\n"
        "        time.sleep(120)  # a close that never returns\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", program], cwd=REPO, capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == exit_for_signal(signal.SIGTERM)
    assert "devices not closed 0.5 s after the stop signal" in done.stderr


# ---- the run lock


def test_a_second_lock_on_a_run_folder_is_refused_and_names_the_holder(tmp_path: Path) -> None:
    with RunLock(tmp_path / "run"), pytest.raises(LockedError) as refused, RunLock(tmp_path / "run"):
        pass
    message = str(refused.value)
    assert f"pid {os.getpid()} on {socket.gethostname()} since " in message
    assert str(tmp_path / "run") in message


def test_a_released_lock_can_be_taken_again(tmp_path: Path) -> None:
    with RunLock(tmp_path):
        pass
    with RunLock(tmp_path) as again:
        assert again.is_open
    assert (tmp_path / LOCK_NAME).is_file()


def test_the_lock_dies_with_its_holder_however_it_ends(tmp_path: Path) -> None:
    program = (
        "import sys, signal\nfrom pathlib import Path\nfrom agent.service.runlock import RunLock\n"
        "RunLock(Path(sys.argv[1])).open()\nprint('locked', flush=True)\nsignal.pause()\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", program, str(tmp_path)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert holder.stdout is not None
    assert holder.stdout.readline() == "locked\n"
    with pytest.raises(LockedError, match=f"pid {holder.pid} "), RunLock(tmp_path):
        pass
    holder.kill()
    holder.wait(timeout=30)
    with RunLock(tmp_path) as taken:
        assert taken.is_open


# ---- the notify protocol


def test_a_notification_is_newline_separated_assignments() -> None:
    payload = notify_payload(ready=True, status="trial 3 of 25:\nexecute", watchdog=True)
    assert payload == b"READY=1\nSTATUS=trial 3 of 25: execute\nWATCHDOG=1\n"
    with pytest.raises(ValueError, match="at least one field"):
        notify_payload()


def test_an_at_sign_names_the_abstract_namespace() -> None:
    assert socket_address("@owmm/notify") == b"\0owmm/notify"
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    with pytest.raises(ValueError, match="absolute path"):
        socket_address("relative")


@pytest.fixture
def notify_socket() -> Iterator[tuple[socket.socket, str]]:
    # Under /tmp: an AF_UNIX path must stay under 108 bytes, which pytest's tmp_path can exceed.
    with tempfile.TemporaryDirectory(prefix="owmm-") as folder:
        path = str(Path(folder) / "notify")
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
            server.bind(path)
            server.settimeout(30)
            yield server, path


def test_the_notifier_sends_one_datagram_to_the_socket(notify_socket: tuple[socket.socket, str]) -> None:
    server, path = notify_socket
    notifier = Notifier(path)
    notifier.send(notify_payload(ready=True, status="devices open"))
    notifier.send(notify_payload(watchdog=True))
    assert server.recv(4096) == b"READY=1\nSTATUS=devices open\n"
    assert server.recv(4096) == b"WATCHDOG=1\n"


def test_without_a_notify_socket_sending_does_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = Notifier.from_environment()
    assert not notifier.enabled
    notifier.send(notify_payload(ready=True))  # no socket, no error


def test_a_supervisor_socket_that_went_away_is_logged_not_raised(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    Notifier(str(tmp_path / "gone")).send(notify_payload(watchdog=True))
    assert "could not notify systemd" in caplog.text
