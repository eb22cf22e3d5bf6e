"""A stand-in for `XArmAPI` with the same call signatures, for driver logic tests without sockets."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any


class FakeXArmAPI:
    """Records velocity commands; `push_report(currents)` plays the SDK's report thread."""

    def __init__(self, ip: str, **_: Any) -> None:
        self.ip = ip
        self.connected = True
        self.version_number = (2, 3, 0)
        self.joints_torque = [0.1] * 7
        self.currents = [0.1] * 7
        self.error_code = 0
        self.velocity_calls: list[list[float]] = []
        self.lock = threading.Lock()
        self._report: Callable[[dict[str, Any]], None] | None = None

    def set_timeout(self, timeout: float) -> float:
        return timeout

    def get_err_warn_code(self) -> tuple[int, list[int]]:
        return 0, [self.error_code, 0]

    def get_state(self) -> tuple[int, int]:
        return 0, 2

    def register_report_callback(self, callback: Callable[[dict[str, Any]], None], **_: Any) -> bool:
        self._report = callback
        self.push_report([0.1] * 6)
        return True

    def push_report(self, currents: list[float]) -> None:
        self.joints_torque = [*currents, 0.0]
        assert self._report is not None
        self._report({"state": 2})

    def vc_set_cartesian_velocity(self, speeds: list[float], **_: Any) -> int:
        with self.lock:
            self.velocity_calls.append(list(speeds))
        return 0

    def disconnect(self) -> None:
        self.connected = False

    def __getattr__(self, name: str) -> Callable[..., int]:
        # set_report_tau_or_i, set_collision_sensitivity, motion_enable, set_mode, set_state, gripper...
        return lambda *args, **kwargs: 0


class BlockingDisconnectXArmAPI(FakeXArmAPI):
    """SDK 1.18.4 after its report receiver blocked for ever: `disconnect()` joins it and never returns.

    Here it returns once the test sets `release` (so the test's own thread ends too).
    """

    def __init__(self, ip: str, **kw: Any) -> None:
        super().__init__(ip, **kw)
        self.release = threading.Event()
        self.disconnect_called = threading.Event()

    def disconnect(self) -> None:
        self.disconnect_called.set()
        self.release.wait()
        super().disconnect()
