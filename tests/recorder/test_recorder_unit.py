"""The recorder on its own: config validation, rotation, the size budget, and that neither a failing
tap nor a failing bag reaches a trial."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from mcap.reader import make_reader

from agent.recorder.config import RecorderConfig
from agent.recorder.recorder import FlightRecorder
from agent.safety import JointCurrents
from agent.taps import Tap
from tests.loop.fakes import Rig
from tests.trials.factory import make_record

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"record": "always"}, "record"),
        ({"chunk_bytes": 10}, "chunk_bytes"),
        ({"max_bag_bytes": 2048, "chunk_bytes": 4096}, "max_bag_bytes"),
        ({"max_total_bytes": 1 << 20, "max_bag_bytes": 1 << 21}, "max_total_bytes"),
        ({"max_chunk_age_s": float("nan")}, "max_chunk_age_s"),
        ({"queue_messages": 0}, "queue_messages"),
    ],
)
def test_a_wrong_setting_is_refused_on_construction_naming_it(changes: dict[str, object], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        RecorderConfig(**changes)  # type: ignore[arg-type]


def test_auto_records_on_the_hardware_backend_only() -> None:
    auto = RecorderConfig()
    assert (auto.enabled_for("hardware"), auto.enabled_for("sim")) == (True, False)
    assert RecorderConfig(record="on").enabled_for("sim")
    assert not RecorderConfig(record="off").enabled_for("hardware")


def _record_trial(recorder: FlightRecorder, run_dir: Path, index: int, samples: int) -> tuple[str, ...]:
    recorder.trial_started(run_dir=run_dir, run_id="r", trial_index=index, stamp_ns=0)
    for k in range(samples):
        recorder.joint_currents(JointCurrents(k + 1, (float(k),) * 6))
    assert recorder.flush()
    return recorder.trial_ended(make_record(index))


def _count(bag: Path, topic: str) -> int:
    with next(bag.glob("*.mcap")).open("rb") as f:
        return sum(1 for _, ch, _ in make_reader(f).iter_messages() if ch.topic == topic)


def test_a_bag_past_its_size_rotates_into_splits_that_together_hold_every_message(tmp_path: Path) -> None:
    config = RecorderConfig(record="on", chunk_bytes=1024, max_bag_bytes=8 * 1024, queue_messages=10_000)
    with FlightRecorder(config) as recorder:
        bags = _record_trial(recorder, tmp_path, 0, 1000)
    assert len(bags) > 1
    assert bags[0] == "bags/r-trial-000000"
    assert bags[1] == "bags/r-trial-000000.1"
    assert sum(_count(tmp_path / b, "/arm/joint_states") for b in bags) == 1000


def test_past_the_budget_the_oldest_bags_are_deleted_and_the_newest_kept(tmp_path: Path) -> None:
    budget = 200 * 1024
    config = RecorderConfig(
        record="on", chunk_bytes=1024, max_bag_bytes=budget, max_total_bytes=budget, queue_messages=10_000
    )
    with FlightRecorder(config) as recorder:
        for index in range(4):
            _record_trial(recorder, tmp_path, index, 600)  # about 140 kB each: one fits, two do not
    deleted = (
        recorder.stats.bags_deleted
    )  # after close: the budget runs after each trial's bag is handed back
    left = sorted(p.name for p in (tmp_path / "bags").iterdir())
    assert left == ["r-trial-000003"]
    assert deleted == 3


def test_the_budget_never_deletes_a_split_of_the_trial_just_recorded(tmp_path: Path) -> None:
    config = RecorderConfig(
        record="on", chunk_bytes=1024, max_bag_bytes=8 * 1024, max_total_bytes=8 * 1024, queue_messages=10_000
    )
    with FlightRecorder(config) as recorder:
        _record_trial(recorder, tmp_path, 0, 300)
        bags = _record_trial(recorder, tmp_path, 1, 300)
    assert len(bags) > 1
    assert sorted(p.name for p in (tmp_path / "bags").iterdir()) == sorted(Path(b).name for b in bags)
    assert sum(_count(tmp_path / b, "/arm/joint_states") for b in bags) == 300


def test_messages_outside_a_trial_are_counted_not_written(tmp_path: Path) -> None:
    with FlightRecorder(RecorderConfig(record="on")) as recorder:
        recorder.joint_currents(JointCurrents(1, (0.0,) * 6))
        assert recorder.stats.unrecorded == 1
        assert recorder.stats.written == 0


def test_a_bag_that_cannot_be_opened_is_logged_and_counted_and_the_trial_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    (tmp_path / "bags").write_text("a file where the bag folder should go")
    with FlightRecorder(RecorderConfig(record="on")) as recorder:
        bags = _record_trial(recorder, tmp_path, 0, 3)
        assert recorder.stats.errors >= 1
    assert bags == ()
    assert "this trial is not recorded" in caplog.text


class _Broken(Tap):
    def joint_currents(self, sample: JointCurrents) -> None:
        raise OSError("disk full")

    def trial_ended(self, record: object) -> tuple[str, ...]:
        raise OSError("disk full")


def test_a_tap_that_raises_is_counted_and_the_run_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rig = Rig(tmp_path / "run")
    rig.robot.taps.add(_Broken())  # the fakes' robot is open already: on the hub, not via attach_tap
    rig.robot.arm.tap = rig.robot.taps
    with caplog.at_level(logging.ERROR):
        summary = rig.loop.run()
    assert summary.trials == 6
    assert rig.robot.taps.errors >= 6  # at least each trial's end
    assert all(rig.store.load_trial(i).bags == () for i in rig.store.trial_indices())
