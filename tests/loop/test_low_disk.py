"""A disk that fills during a run: the run stops before the next trial writes or moves (exit 2), whole."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any, NamedTuple

import pytest

from agent.loop import LoopConfig, LoopProgress, LowDiskSpaceError
from agent.service.exits import EXIT_PERMANENT, exit_status
from tests.loop.fakes import Rig

pytestmark = pytest.mark.unit


class Usage(NamedTuple):
    total: int
    used: int
    free: int


def test_the_run_stops_before_the_trial_that_would_not_fit_and_resumes_once_room_is_made(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    free_mib = [1024.0]

    def usage(path: Any) -> Usage:
        return Usage(2**40, 0, round(free_mib[0] * 2**20))

    monkeypatch.setattr(shutil, "disk_usage", usage)
    rig = Rig(tmp_path / "run", iterations=2, rollouts=2)

    def progressed(p: LoopProgress) -> None:
        rig.progress.append(p)
        if p.trial_number == 3:
            free_mib[0] = 100.0  # the fourth trial would start with 100 MiB left (default floor 256)

    rig.loop.on_progress = progressed
    with pytest.raises(LowDiskSpaceError, match=r"100 MiB free .* min_free_disk_mib = 256") as stopped:
        rig.loop.run()
    assert exit_status(stopped.value) == EXIT_PERMANENT
    assert stopped.value.cause == "low_disk"
    assert rig.store.trial_indices() == [0, 1, 2]  # three whole trials, none half-written
    assert rig.executor.calls == 3  # the fourth never moved
    rig.store.verify()  # every record whole

    free_mib[0] = 1024.0
    again = Rig(tmp_path / "run", iterations=2, rollouts=2)
    summary = again.loop.run()
    assert summary.trials == 4


def test_zero_turns_the_check_off_and_the_floor_is_validated() -> None:
    assert LoopConfig(min_free_disk_mib=0.0).min_free_disk_mib == 0.0
    with pytest.raises(ValueError, match="min_free_disk_mib"):
        LoopConfig(min_free_disk_mib=-1.0)
