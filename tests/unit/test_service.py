"""agent/service: exit statuses, the stop on a signal, the run lock and the notify protocol."""

from __future__ import annotations

import errno
import signal
from pathlib import Path

import pytest

from agent.errors import ConfigError, DataError, DeviceConnectionError, LockedError, SafetyTripError
from agent.service.exits import EXIT_PERMANENT, EXIT_RETRY, exit_for_signal, exit_status

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]


# ---- exit statuses


@pytest.mark.parametrize(
    ("error", "status"),
    [
        (ConfigError("wrong value"), EXIT_PERMANENT),
        (DataError("damaged file"), EXIT_PERMANENT),
        (LockedError("held by pid 1"), EXIT_PERMANENT),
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
