"""The exit statuses of `owmm`, in one place: systemd/owmm-agent.service's Restart policy acts on them.

- 0 `EXIT_DONE`: the command finished (a finished run resumed is finished too).
- 2 `EXIT_PERMANENT`: running again cannot help: a wrong config, flag or object, a missing or damaged
  file, a run folder that cannot be written or whose disk is full, a run folder locked by another
  process, a run that stopped after `max_consecutive_failed_trials` failed trials in a row or on a
  policy update that went NaN or inf (`on_non_finite_update = "stop"`): a person looks first.
  argparse uses 2 for a usage error too. The unit does not restart it
  (`RestartPreventExitStatus=2`).
- 3 `EXIT_RETRY`: a device fault, a safety trip, a robot that could not be made ready; a restart may
  clear it, and the unit restarts (and the run resumes).
- 128 + signal (130 SIGINT, 143 SIGTERM) `exit_for_signal`: stopped on request; motion was zeroed and
  the devices closed. The unit counts these as a clean stop (`SuccessExitStatus=130 143`).
- 1: anything else is a bug; Python prints the traceback and exits 1 (the unit restarts it, within
  systemd's start limit).
"""

from __future__ import annotations

import errno

from agent.errors import AgentError, ConfigError, DataError, LockedError, OperatorNeededError

EXIT_DONE = 0
EXIT_PERMANENT = 2
EXIT_RETRY = 3

# An OSError with one of these is about the files, the disk or the permissions: it stays until a
# person acts. Any other OSError (ENODEV, ENETDOWN, ECONNREFUSED, EIO, ...) is a device or a link.
_PERMANENT_ERRNOS = frozenset(
    {
        errno.ENOSPC,
        errno.EDQUOT,
        errno.EROFS,
        errno.EACCES,
        errno.EPERM,
        errno.ENOENT,
        errno.ENOTDIR,
        errno.EISDIR,
        errno.ENAMETOOLONG,
        errno.ELOOP,
    }
)


def exit_for_signal(signum: int) -> int:
    """The shell's convention: 128 + the signal's number."""
    return 128 + signum


def exit_status(err: BaseException) -> int | None:
    """The status for an expected error, or None for one that is a bug (the caller lets it raise)."""
    if isinstance(err, (ConfigError, DataError, LockedError, OperatorNeededError)):
        return EXIT_PERMANENT
    if isinstance(err, AgentError):
        return EXIT_RETRY
    if isinstance(err, OSError):
        return EXIT_PERMANENT if err.errno in _PERMANENT_ERRNOS else EXIT_RETRY
    return None
