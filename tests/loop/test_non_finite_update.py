"""A policy update refused as non-finite: the run goes on at the previous version, or stops (exit 2)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.loop import LoopConfig, NonFiniteUpdateStopError
from agent.service.exits import EXIT_PERMANENT, exit_status
from tests.loop.fakes import Rig

pytestmark = pytest.mark.unit


def test_skip_records_the_refused_update_and_the_next_iteration_samples_the_previous_version(
    tmp_path: Path,
) -> None:
    rig = Rig(tmp_path / "run", iterations=3, rollouts=2)
    rig.policy.refuse_updates = 1
    summary = rig.loop.run()

    updates = rig.store.updates()
    assert [(u.from_version, u.to_version) for u in updates] == [(0, 0), (0, 1), (1, 2)]
    assert updates[0].refused is not None
    assert "the loss is nan" in updates[0].refused
    assert [u.refused for u in updates[1:]] == [None, None]
    assert [s.policy_version for s in rig.store.summaries()] == [0, 0, 0, 0, 1, 1]
    assert any("update after iteration 1 was refused" in n for n in rig.store.load_trial(2).notes)
    assert summary.policy_version == 2
    assert sorted(p.name for p in rig.store.checkpoint_dir.iterdir()) == [
        "policy-0000.json", "policy-0001.json", "policy-0002.json"
    ]  # fmt: skip


def test_stop_ends_the_run_with_a_permanent_error_and_writes_no_update(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=2, rollouts=2, on_non_finite_update="stop")
    rig.policy.refuse_updates = 1
    with pytest.raises(NonFiniteUpdateStopError, match="on_non_finite_update = 'stop'") as caught:
        rig.loop.run()

    assert exit_status(caught.value) == EXIT_PERMANENT
    assert caught.value.cause == "non_finite_update"
    state = rig.store.read_state()
    assert (state.trials_done, state.updates_done, state.policy_version) == (2, 0, 0)
    assert rig.store.updates() == []
    assert [p.name for p in rig.store.checkpoint_dir.iterdir()] == ["policy-0000.json"]


def test_a_resume_redoes_the_stopped_update_before_the_next_trial(tmp_path: Path) -> None:
    first = Rig(tmp_path / "run", iterations=2, rollouts=2, on_non_finite_update="stop")
    first.policy.refuse_updates = 1
    with pytest.raises(NonFiniteUpdateStopError):
        first.loop.run()

    still = Rig(tmp_path / "run", iterations=2, rollouts=2, on_non_finite_update="stop")
    still.policy.refuse_updates = 1
    with pytest.raises(NonFiniteUpdateStopError):
        still.loop.run()
    assert still.store.trial_indices() == [0, 1]  # stopped again before a trial ran

    fixed = Rig(tmp_path / "run", iterations=2, rollouts=2, on_non_finite_update="stop")
    summary = fixed.loop.run()
    assert (summary.trials, summary.policy_version) == (4, 2)
    assert [u.refused for u in fixed.store.updates()] == [None, None]


def test_the_setting_is_validated_on_construction() -> None:
    with pytest.raises(ValueError, match="on_non_finite_update"):
        LoopConfig(on_non_finite_update="ignore")  # type: ignore[arg-type]
