"""The vcan runner's guest priority: OWMM_VCAN_GUEST_NICE, read and checked before a guest boots."""

from __future__ import annotations

import pytest

from tests.vcan.routes.common import RouteUnavailableError, guest_niceness

pytestmark = pytest.mark.unit


def test_the_guest_runs_above_the_hosts_other_work_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OWMM_VCAN_GUEST_NICE", raising=False)
    assert guest_niceness() == -10


@pytest.mark.parametrize(("raw", "value"), [("0", 0), ("", 0), ("5", 5), ("-20", -20)])
def test_a_set_niceness_is_used(monkeypatch: pytest.MonkeyPatch, raw: str, value: int) -> None:
    monkeypatch.setenv("OWMM_VCAN_GUEST_NICE", raw)
    assert guest_niceness() == value


@pytest.mark.parametrize("raw", ["high", "-21", "20", "1.5"])
def test_a_wrong_niceness_is_refused_naming_the_range(monkeypatch: pytest.MonkeyPatch, raw: str) -> None:
    monkeypatch.setenv("OWMM_VCAN_GUEST_NICE", raw)
    with pytest.raises(RouteUnavailableError, match="expected a niceness, -20 to 19"):
        guest_niceness()
