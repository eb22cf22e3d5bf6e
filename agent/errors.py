"""The agent's exception tree: one root, a few families, each also its matching builtin.

Callers catch `AgentError` to contain a failure, or a builtin (`TimeoutError`, `ValueError`,
`ConnectionError`) where that is the natural question. Every boundary re-raises `from err`.
"""


class AgentError(Exception):
    """Root of every error the agent raises on purpose."""


class ConfigError(AgentError, ValueError):
    """A configuration key or value is wrong; the message names the key, the value and what was expected."""


class DeviceError(AgentError):
    """A device cannot do what was asked (not connected, refused, faulted)."""


class DeviceConnectionError(DeviceError, ConnectionError):
    """A device link is down or could not be opened."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer or report in time."""


class StaleDataError(DeviceError, TimeoutError):
    """The newest sample is older than the caller allows."""


class ProtocolError(DeviceError, ValueError):
    """Bytes on a wire do not decode (wrong length, bad field, unknown layout)."""


class SafetyTripError(AgentError):
    """A safety limit tripped; motion is stopped and stays latched until an explicit reset."""


class ClosedError(AgentError, RuntimeError):
    """An object was used before `open()` or after `close()`."""


class DataError(AgentError, ValueError):
    """A stored record (episode, trial, checkpoint, calibration) is missing, corrupt or mismatched."""


class OperatorNeededError(AgentError):
    """A stop that a restart cannot clear (trials failing in a row): a person must look first."""


class NonFiniteUpdateError(OperatorNeededError, ArithmeticError):
    """A policy update whose loss, gradients, weights or optimiser state went NaN or inf: it was
    refused and undone (the previous version stays current). Rerunning it gives the same result, so it
    is permanent until a person changes the settings."""


class LockedError(AgentError):
    """A resource another process holds (a run folder); the message says who holds it."""
