"""Joint-current models for the mock controller: a protocol the pybullet harness can implement.

The default is a simple analytic stand-in: gravity load on the pitch joints, viscous friction, and
an injectable spike (the fault switch a safety test uses). Currents in A, one per arm joint.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from typing import Protocol


class CurrentModel(Protocol):
    """Gives the joint currents for the arm's state; called from the mock's physics loop."""

    def currents(self, q: Sequence[float], qd: Sequence[float], stamp_ns: int) -> tuple[float, ...]:
        """Six joint currents in A for angles `q` (rad), rates `qd` (rad/s), at monotonic `stamp_ns`."""
        ...


class TorqueCurrentModel:
    """Currents from externally supplied joint torques: I = tau / k_t (the harness feeds `set_torques`)."""

    def __init__(self, torque_constants_nm_a: Sequence[float]) -> None:
        self.torque_constants_nm_a = tuple(torque_constants_nm_a)
        self._torques = (0.0,) * len(self.torque_constants_nm_a)
        self._lock = threading.Lock()

    def set_torques(self, torques_nm: Sequence[float]) -> None:
        with self._lock:
            self._torques = tuple(float(t) for t in torques_nm)

    def currents(self, q: Sequence[float], qd: Sequence[float], stamp_ns: int) -> tuple[float, ...]:
        with self._lock:
            return tuple(t / k for t, k in zip(self._torques, self.torque_constants_nm_a, strict=True))


class DefaultCurrentModel:
    """I_i = g_i(q) + b_i * qd_i + spike_i(t): a gravity term on joints 2, 3, 5, friction, a spike."""

    def __init__(
        self,
        gravity_a: Sequence[float] = (0.0, 1.6, 1.0, 0.0, 0.25, 0.0),
        friction_a_per_rad_s: Sequence[float] = (0.8, 0.8, 0.6, 0.3, 0.3, 0.2),
        idle_a: float = 0.05,
    ) -> None:
        self.gravity_a = tuple(gravity_a)
        self.friction_a_per_rad_s = tuple(friction_a_per_rad_s)
        self.idle_a = idle_a
        self._lock = threading.Lock()
        self._spike: tuple[int, float, int] | None = None  # joint index, amps, end ns

    def inject_spike(self, joint: int, amps: float, start_ns: int, duration_s: float) -> None:
        """Add `amps` to joint `joint` (0-based) from `start_ns` for `duration_s`."""
        if not 0 <= joint < len(self.gravity_a):
            raise ValueError(f"joint {joint} out of range 0..{len(self.gravity_a) - 1}")
        with self._lock:
            self._spike = (joint, float(amps), start_ns + round(duration_s * 1e9))

    def clear_spike(self) -> None:
        """End an injected spike now (the control socket's `reset`: power-on has none)."""
        with self._lock:
            self._spike = None

    def currents(self, q: Sequence[float], qd: Sequence[float], stamp_ns: int) -> tuple[float, ...]:
        # Pitch joints carry the arm's weight: the load follows cos of the accumulated pitch angle.
        pitch2 = q[1]
        pitch3 = q[1] + q[2]
        pitch5 = pitch3 + q[4]
        load = (0.0, math.sin(pitch2) + 0.6 * math.cos(pitch3), math.cos(pitch3), 0.0, math.cos(pitch5), 0.0)
        out = [
            self.idle_a + g * lo + b * v
            for g, lo, b, v in zip(self.gravity_a, load, self.friction_a_per_rad_s, qd, strict=True)
        ]
        with self._lock:
            spike = self._spike
            if spike is not None and stamp_ns >= spike[2]:
                self._spike = spike = None
        if spike is not None:
            out[spike[0]] += spike[1]
        return tuple(out)
