"""SE(2) algebra and the speed clamps the device base classes apply in their send paths."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.arm.interface import ArmLimits
from agent.base.interface import BaseLimits, MobileBase, WheelOdometry
from agent.types import BodyTwist, Pose2D, Twist3D, wrap_angle

pytestmark = pytest.mark.unit

finite = st.floats(-10.0, 10.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


poses = st.builds(Pose2D, finite, finite, angle)


@given(poses, poses)
def test_relative_to_inverts_compose(origin: Pose2D, local: Pose2D) -> None:
    back = origin.compose(local).relative_to(origin)
    assert back.x == pytest.approx(local.x, abs=1e-9)
    assert back.y == pytest.approx(local.y, abs=1e-9)
    assert math.cos(back.yaw - local.yaw) == pytest.approx(1.0, abs=1e-9)


def test_compose_rotates_the_offset_into_the_parent_frame() -> None:
    moved = Pose2D(1.0, 0.0, math.pi / 2).compose(Pose2D(1.0, 0.0, 0.0))
    assert moved.x == pytest.approx(1.0)
    assert moved.y == pytest.approx(1.0)


@given(st.floats(-100.0, 100.0, allow_nan=False))
def test_wrap_angle_range(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)


def test_base_clamp_keeps_direction_and_limits_norm() -> None:
    limits = BaseLimits(max_linear_speed=0.5, max_angular_speed=1.0)
    sent = limits.clamp_speed(BodyTwist(3.0, 4.0, -2.0))
    assert math.hypot(sent.vx, sent.vy) == pytest.approx(0.5)
    assert sent.vx / sent.vy == pytest.approx(0.75)
    assert sent.wz == -1.0


def test_arm_clamp_scales_linear_and_angular_separately() -> None:
    limits = ArmLimits(max_linear_speed=0.1, max_angular_speed=0.5)
    sent = limits.clamp(Twist3D(0.0, 0.0, 0.2, 0.0, 0.0, 0.25))
    assert sent.vz == pytest.approx(0.1)
    assert sent.wz == pytest.approx(0.25)


def test_limits_reject_non_positive_values() -> None:
    with pytest.raises(ValueError, match="max_linear_speed"):
        BaseLimits(max_linear_speed=0.0)
    with pytest.raises(ValueError, match="max_command_duration"):
        ArmLimits(max_command_duration=float("nan"))


class _RecordingBase(MobileBase):
    def __init__(self) -> None:
        super().__init__(limits=BaseLimits())
        self.sent: list[BodyTwist] = []

    def _set_twist(self, twist: BodyTwist) -> BodyTwist:
        self.sent.append(twist)
        return twist

    def _wheel_odometry(self, max_age_s: float | None) -> WheelOdometry:
        raise NotImplementedError


def test_non_finite_base_twist_is_refused_and_zero_is_commanded() -> None:
    with _RecordingBase() as base:
        with pytest.raises(ValueError, match="non-finite twist"):
            base.set_twist(BodyTwist(float("nan"), 0.0, 0.0))
        assert base.sent == [BodyTwist()]
