"""The map from (C, c) to the 9-D control vector (system.md, Action space)."""

from __future__ import annotations

import pytest

from agent.primitives import PrimitiveConfig, control_vector
from agent.types import PrimitiveType

pytestmark = pytest.mark.unit

CFG = PrimitiveConfig(unlock_max_press_speed=0.01)


def test_unlock_uses_only_v_z_and_v_yaw() -> None:
    v = control_vector(PrimitiveType.UNLOCK, 0.5, CFG)
    assert v.v_yaw == pytest.approx(0.5 * CFG.unlock_max_yaw_rate)
    assert v.v_z == pytest.approx(-0.5 * CFG.unlock_max_press_speed)
    assert [x for i, x in enumerate(v) if i not in (2, 3)] == [0.0] * 7


def test_unlock_sign_picks_the_turn_and_always_presses_down() -> None:
    ccw = control_vector(PrimitiveType.UNLOCK, -0.5, CFG)
    assert ccw.v_yaw < 0.0
    assert ccw.v_z < 0.0


def test_rotate_uses_only_v_yaw() -> None:
    v = control_vector(PrimitiveType.ROTATE, -1.0, CFG)
    assert v.v_yaw == pytest.approx(-CFG.rotate_max_yaw_rate)
    assert [x for i, x in enumerate(v) if i != 3] == [0.0] * 8


def test_open_uses_only_the_base_forward_speed() -> None:
    v = control_vector(PrimitiveType.OPEN, -0.4, CFG)
    assert v.V_x == pytest.approx(-0.4 * CFG.open_max_speed)
    assert [x for i, x in enumerate(v) if i != 6] == [0.0] * 8


def test_parameters_outside_the_unit_interval_are_clipped() -> None:
    assert control_vector(PrimitiveType.OPEN, 3.0, CFG).V_x == pytest.approx(CFG.open_max_speed)


def test_config_rejects_a_non_positive_speed() -> None:
    with pytest.raises(ValueError, match="open_max_speed"):
        PrimitiveConfig(open_max_speed=0.0)
