"""The stop signal's exception, kept where a driver can raise it again after a vendor SDK swallowed it.

`agent.service.stop` raises `StopRequested` in the main thread from its signal handler. A signal that
lands while the main thread waits inside a vendor SDK is lost there: the xArm SDK waits on its reply
queue under a bare `except:` and returns -1, and the run goes on as if nothing came. So the handler
notes each stop it raises here, and a driver compares the count around each vendor call
(`stop_raised_count`, `reraise_swallowed_stop`): a stop raised during the call that did not come out
of it was swallowed, and is raised again where the call returns.
"""

from __future__ import annotations

import threading

_raised: list[BaseException] = []


def note_stop_raised(err: BaseException) -> None:
    """Called by the signal handler just before it raises `err`."""
    _raised.append(err)


def stop_raised_count() -> int:
    """How many stops were raised so far (take it before a vendor call)."""
    return len(_raised)


def reraise_swallowed_stop(count_before: int) -> None:
    """Raise again the stop raised since `count_before` that the call in between swallowed; in the main
    thread only, where the handler raised it (a driver's own threads go on until it closes)."""
    if len(_raised) > count_before and threading.current_thread() is threading.main_thread():
        raise _raised[count_before]
