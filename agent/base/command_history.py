"""What the base was told since its newest feedback: carries a late pose to now (a Smith predictor).

Feedback read late (seconds, on a loaded machine: a receive backlog) says where the base was, not
where it is; a servo that drives on it overshoots and oscillates. The base follows its commands under
the acceleration limits the servos already respect, so the twists sent since the feedback's stamp say
how far it has gone since. Used by the return to start (agent.odometry.return_to_start) and the primitives'
alignment servo (agent.primitives.executor).
"""

from __future__ import annotations

from collections import deque

from agent.base.ranger_kinematics import integrate_twist
from agent.types import BodyTwist, Pose2D


class CommandHistory:
    """The twists sent, each with the time it went out; dropped once feedback is newer than their hold."""

    def __init__(self) -> None:
        self._sent: deque[tuple[int, BodyTwist]] = deque()  # (from_ns, twist), oldest first

    def record(self, from_ns: int, twist: BodyTwist) -> None:
        self._sent.append((from_ns, twist))

    def clear(self) -> None:
        self._sent.clear()

    def carried(self, pose: Pose2D, stamp_ns: int, now_ns: int) -> Pose2D:
        """`pose`, measured at `stamp_ns`, carried to `now_ns` by every twist held since:
        p(now) = p(stamp) ⊕ exp(u_1·t_1) ⊕ … ⊕ exp(u_k·t_k), t_i the part of u_i's hold after the stamp."""
        if not self._sent:
            return pose
        while len(self._sent) > 1 and self._sent[1][0] <= stamp_ns:
            self._sent.popleft()  # commands that ended before the measurement
        untils = [*(from_ns for from_ns, _ in list(self._sent)[1:]), now_ns]
        for (from_ns, twist), until_ns in zip(self._sent, untils, strict=True):
            held_s = (until_ns - max(from_ns, stamp_ns)) * 1e-9
            if held_s > 0.0:
                pose = integrate_twist(pose, twist, held_s)
        return pose


__all__ = ["CommandHistory"]
