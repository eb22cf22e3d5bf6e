"""Loading the vendor SDK (`xarm-python-sdk`) with its process-wide side effects contained.

What the SDK does to the whole process, and what this module does about it:
- it calls `socket.setdefaulttimeout(1)` every time it opens a socket (the command socket at connect,
  the report socket at connect *and on every report reconnect*, from its own thread). Its own sockets
  set `settimeout(1)` explicitly, so the default is not needed: the SDK's socket module is replaced by a
  proxy whose `setdefaulttimeout` only logs. `guard_default_timeout()` also restores the previous default
  if anything else changed it during a call.
- it prints to stdout (`SDK_VERSION` at import, `ROBOT_IP ...` at connect, state notices): its modules'
  `print` is rebound to this module's logger, and the import itself runs under `redirect_stdout`.
- its loggers write to stdout (a private `Logger` with a `StreamHandler(sys.stdout)`, and the
  `origin.print` logger in the standard tree, which would also propagate to the agent's root handlers):
  their handlers are replaced by one that forwards to `agent.arm.sdk` at DEBUG, and propagation is off;
  its deprecated `logger.warn` (a DeprecationWarning per velocity command) is aliased to `warning`.
- it creates `~/.UFACTORY/log/xarm/sdk` at import (nothing is written there by the calls we use).
- a deadlock of SDK 1.18.4 (seen under load): its report receiver drops a stale frame with
  `if rx_que.qsize() > 1: rx_que.get()`, racing the SDK's reader of the same queue; when the reader
  empties it in between, that `get()` blocks for ever and the reports stop on an open socket. Every
  report socket the SDK opens gets a queue whose blocking `get()` without a timeout cannot block.
  The driver also survives the deadlock itself (a report loss past a bound drops the SDK instance).
"""

from __future__ import annotations

import contextlib
import io
import logging
import queue
import socket
import sys
import threading
from collections.abc import Iterator
from typing import Any

log = logging.getLogger("agent.arm.sdk")

_load_lock = threading.Lock()
_api_class: Any = None


class _ForwardToAgentLog(logging.Handler):
    """Re-emit every SDK record on `agent.arm.sdk` at DEBUG (the driver reports what matters itself)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage()
        except Exception:  # a malformed SDK log call must not surface anywhere
            message = str(record.msg)
        log.debug("[%s] %s", record.levelname, message)

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802  (logging's API)
        """The default prints a traceback to stderr; the agent inherits nothing from the SDK."""


def _sdk_print(*args: object, sep: str | None = " ", end: str | None = "\n", **_: object) -> None:
    log.debug("%s", (sep if sep is not None else " ").join(str(a) for a in args))


class _SocketWithoutGlobalTimeout:
    """The `socket` module as the SDK's socket code sees it, minus the process-wide default timeout."""

    def __getattr__(self, name: str) -> Any:
        return getattr(socket, name)

    @staticmethod
    def setdefaulttimeout(timeout: float | None) -> None:
        log.debug("SDK asked for socket.setdefaulttimeout(%s); not applied to the process", timeout)


class _ReportQueue(queue.Queue[Any]):
    """The report socket's queue: a blocking `get()` without a timeout takes an item only if one is there.

    Only the SDK's report receiver calls it so (to drop a stale frame; it ignores the value); the
    SDK's reader always passes a timeout, which keeps its meaning.
    """

    def get(self, block: bool = True, timeout: float | None = None) -> Any:
        if block and timeout is None:
            try:
                return super().get(block=False)
            except queue.Empty:
                return b""
        return super().get(block, timeout)


def _report_safe_socket_port(socket_port_class: Any) -> Any:
    """A subclass of the SDK's `SocketPort` whose report sockets get a `_ReportQueue`."""
    if getattr(socket_port_class, "_owmm_report_safe", False):
        return socket_port_class

    class ReportSafeSocketPort(socket_port_class):  # type: ignore[misc]
        _owmm_report_safe = True

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            if self.port_type == "report-socket" and type(self.rx_que) is queue.Queue:
                # In place (no new attributes), so the receiver thread started above sees it at once.
                self.rx_que.__class__ = _ReportQueue

    return ReportSafeSocketPort


def _rebind_prints() -> None:
    for name, module in list(sys.modules.items()):
        if module is not None and (name == "xarm" or name.startswith("xarm.")):
            module.print = _sdk_print  # type: ignore[attr-defined]  # module global shadows the builtin


def xarm_api_class() -> Any:
    """`xarm.wrapper.XArmAPI`, imported once with stdout, logging and the socket default contained."""
    global _api_class  # noqa: PLW0603  (one import per process)
    with _load_lock:
        if _api_class is not None:
            _rebind_prints()  # modules the SDK imported lazily since
            return _api_class
        captured = io.StringIO()
        with guard_default_timeout(), contextlib.redirect_stdout(captured):
            from xarm.core.comm import socket_port  # noqa: PLC0415
            from xarm.core.utils import log as sdk_log  # noqa: PLC0415
            from xarm.wrapper import XArmAPI  # noqa: PLC0415
            from xarm.x3 import base as x3_base  # noqa: PLC0415
        for line in captured.getvalue().splitlines():
            log.debug("%s", line)
        forward = _ForwardToAgentLog()
        for sdk_logger in (sdk_log.logger, sdk_log.origin_logger):
            for handler in list(sdk_logger.handlers):
                sdk_logger.removeHandler(handler)
            sdk_logger.addHandler(forward)
            sdk_logger.propagate = False
        # `logger.warn(...)` would raise a DeprecationWarning in the agent on every mode reminder.
        sdk_log.logger.warn = sdk_log.logger.warning
        socket_port.socket = _SocketWithoutGlobalTimeout()
        x3_base.SocketPort = _report_safe_socket_port(x3_base.SocketPort)
        _rebind_prints()
        _api_class = XArmAPI
        return _api_class


@contextlib.contextmanager
def guard_default_timeout() -> Iterator[None]:
    """Restore `socket.getdefaulttimeout()` after the block if anything inside changed it."""
    before = socket.getdefaulttimeout()
    try:
        yield
    finally:
        if socket.getdefaulttimeout() != before:
            log.debug("restoring socket default timeout %s", before)
            socket.setdefaulttimeout(before)


DISCONNECT_THREAD_NAME = "owmm-xarm-disconnect"
_REPORT_WAKEUPS = 4  # more than the SDK's report reader can take from the queue before it sees the close


def disconnect_quickly(api: Any, timeout_s: float = 2.0) -> bool:
    """`api.disconnect()`, bounded by `timeout_s` and never raising; True if the SDK finished in time.

    The SDK's `disconnect()` joins its socket threads without a time limit, and SDK 1.18.4's report
    receiver can block for ever in `rx_que.get()` (its `qsize() > 1` check races the reader of the same
    queue), so the call runs in a daemon thread (`owmm-xarm-disconnect`) joined for at most `timeout_s`;
    past that it is abandoned (it cannot keep the process alive, and the command socket is closed first,
    so nothing it does can command motion). Before it, three guarded touches of SDK internals:
    the command stream is marked closed (else the report thread sleeps 2 s in a report reconnect and
    `disconnect()` waits for it), the report socket is closed, and a few empty items are put on the
    report queue, which wakes a receiver blocked in that `get()` so that it sees the close and ends.
    """
    arm = getattr(api, "_arm", None)
    stream = getattr(arm, "_stream", None)
    if stream is not None and hasattr(stream, "_connected"):
        stream._connected = False
    report = getattr(arm, "_stream_report", None)
    with contextlib.suppress(Exception):
        if report is not None:
            report.close()  # the SDK's own close: alive = False, shutdown, close
    _wake_report_receiver(report)
    helper = threading.Thread(target=_disconnect, args=(api,), name=DISCONNECT_THREAD_NAME, daemon=True)
    helper.start()
    helper.join(timeout_s)
    if helper.is_alive():
        log.warning("xArm SDK disconnect still blocked after %s s; abandoned (daemon thread)", timeout_s)
        return False
    return True


def _disconnect(api: Any) -> None:
    try:
        api.disconnect()
    except Exception:
        log.debug("SDK disconnect raised", exc_info=True)


def _wake_report_receiver(report: Any) -> None:
    rx_que = getattr(report, "rx_que", None)
    if not isinstance(rx_que, queue.Queue):
        return
    for _ in range(_REPORT_WAKEUPS):
        try:
            rx_que.put_nowait(b"")
        except queue.Full:
            return


def controller_error_words(code: int) -> str:
    """The SDK's English title for a controller error code (x_code.ControllerErrorCodeMap)."""
    from xarm.core.config.x_code import ControllerError  # noqa: PLC0415

    return str(ControllerError(code).title["en"]) if code else "no error"


def controller_warn_words(code: int) -> str:
    from xarm.core.config.x_code import ControllerWarn  # noqa: PLC0415

    return str(ControllerWarn(code).title["en"]) if code else "no warning"


_API_CODE_WORDS = {
    -1: "not connected (command socket closed)",
    -2: "not ready (not enabled or state not set)",
    -3: "API exception",
    -9: "emergency stop / stopped state",
    1: "the controller has an uncleared error",
    2: "the controller has a warning",
    3: "reply timeout",
    4: "reply length error",
    5: "reply transaction id error",
    6: "reply protocol id error",
    7: "reply register mismatch",
    8: "write to the socket failed",
    9: "state not ready (state 4/5, motors disabled or error)",
    10: "result invalid",
    11: "other error",
    12: "parameter error",
}


def api_code_words(code: int) -> str:
    """Words for an SDK API return code (x3/code.py APIState, core UxbusState)."""
    return _API_CODE_WORDS.get(code, f"API code {code}")
