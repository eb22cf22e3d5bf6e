"""The trial store: durable records, a browseable folder, and resume that neither loses nor repeats."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from agent.errors import DataError
from agent.trials import RunState, TrialStore, UpdateRecord
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit


@pytest.fixture
def store(tmp_path: Path) -> TrialStore:
    return TrialStore.create(tmp_path / "run-test", MANIFEST)


def _fields(record: object) -> dict[str, object]:
    values = {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}  # type: ignore[arg-type]
    return {k: v for k, v in values.items() if k not in ("start_rgb", "start_depth_m", "final_rgb")}


def test_a_trial_reads_back_exactly_as_written(store: TrialStore) -> None:
    record = make_record(1, tripped=True)
    store.write_trial(record)
    loaded = store.load_trial(1)
    assert _fields(loaded) == _fields(record)
    assert np.array_equal(loaded.start_rgb, record.start_rgb)
    assert loaded.start_depth_m is not None
    assert record.start_depth_m is not None
    assert np.array_equal(loaded.start_depth_m, record.start_depth_m)
    assert loaded.final_rgb is not None
    assert record.final_rgb is not None
    assert np.array_equal(loaded.final_rgb, record.final_rgb)


def test_a_record_written_with_an_exploration_scale_still_loads(store: TrialStore) -> None:
    record = make_record(1)
    store.write_trial(record)
    path = store.trial_dir(1) / "record.json"
    wrapped = json.loads(path.read_text())
    wrapped["body"]["action"]["exploration_scale"] = 1.5  # as written while explore_growth existed
    canonical = json.dumps(wrapped["body"], sort_keys=True, separators=(",", ":"))
    wrapped["sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    path.write_text(json.dumps(wrapped))
    assert store.load_trial(1).action == record.action


def test_the_bags_are_kept_and_a_record_from_before_the_recorder_has_none(store: TrialStore) -> None:
    store.write_trial(dataclasses.replace(make_record(0), bags=("bags/run-trial-000000",)))
    assert store.load_trial(0).bags == ("bags/run-trial-000000",)
    store.write_trial(make_record(1))
    path = store.trial_dir(1) / "record.json"
    wrapped = json.loads(path.read_text())
    del wrapped["body"]["bags"]  # as written before the field existed
    canonical = json.dumps(wrapped["body"], sort_keys=True, separators=(",", ":"))
    wrapped["sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    path.write_text(json.dumps(wrapped))
    assert store.load_trial(1).bags == ()


def test_a_trial_is_a_browseable_folder(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    folder = store.run_dir / "trials" / "000000"
    assert sorted(p.name for p in folder.iterdir()) == ["I_f.png", "I_s.png", "I_s_depth.npy", "record.json"]


def test_a_trial_written_twice_is_refused(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    with pytest.raises(DataError, match="not counting it twice"):
        store.write_trial(make_record(0))


def test_a_corrupted_image_is_a_data_error(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    png = store.trial_dir(0) / "I_s.png"
    data = bytearray(png.read_bytes())
    data[-20] ^= 0xFF
    png.write_bytes(bytes(data))
    with pytest.raises(DataError, match="checksum"):
        store.load_trial(0)


def test_an_edited_record_is_a_data_error(store: TrialStore) -> None:
    store.write_trial(make_record(0, reward=0))
    path = store.trial_dir(0) / "record.json"
    path.write_text(path.read_text().replace('"reward": 0', '"reward": 1'))
    with pytest.raises(DataError, match="checksum"):
        store.load_trial(0)


def test_a_run_opens_again_with_its_manifest(store: TrialStore) -> None:
    assert TrialStore.open_existing(store.run_dir).manifest == MANIFEST


def test_creating_over_an_existing_run_is_refused(store: TrialStore) -> None:
    with pytest.raises(DataError, match="already exists"):
        TrialStore.create(store.run_dir, MANIFEST)


def test_recover_removes_a_torn_trial_folder_and_temp_files(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    store.write_state(dataclasses.replace(store.read_state(), trials_done=1))
    torn = store.run_dir / "trials" / ".000001.tmp"
    torn.mkdir()
    (torn / "I_s.png").write_bytes(b"half")
    (store.run_dir / ".state.json.abc.tmp").write_bytes(b"{")
    recovery = store.recover()
    assert (torn.exists(), len(recovery.repaired), store.trial_indices()) == (False, 2, [0])


def test_recover_advances_a_state_that_lags_a_committed_trial(store: TrialStore) -> None:
    record = make_record(0)
    store.write_state(dataclasses.replace(store.read_state(), in_flight_trial=0))
    store.write_trial(record)  # crash here: state not advanced
    recovery = store.recover()
    assert (recovery.state.trials_done, recovery.state.next_start_pose, recovery.lost_trial) == (
        1,
        record.next_start_pose,
        None,
    )


def test_recover_adopts_an_update_whose_state_was_not_advanced(store: TrialStore) -> None:
    for i in range(2):
        store.write_trial(make_record(i))
    store.write_state(dataclasses.replace(store.read_state(), trials_done=2))
    store.write_update(UpdateRecord(iteration=0, from_version=0, to_version=1, trial_indices=(0, 1),
                                    skipped=False, duration_s=0.1, wall_time_ns=0))  # fmt: skip
    state = store.recover().state
    assert (state.updates_done, state.policy_version) == (1, 1)


def test_recover_reports_the_trial_that_was_in_flight(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    store.write_state(dataclasses.replace(store.read_state(), trials_done=1, in_flight_trial=1))
    recovery = store.recover()
    assert (recovery.lost_trial, recovery.state.in_flight_trial, store.read_state().in_flight_trial) == (
        1,
        None,
        None,
    )


def test_recover_refuses_a_state_ahead_of_the_records(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    store.write_state(dataclasses.replace(store.read_state(), trials_done=2))
    with pytest.raises(DataError, match="claims 2 trials"):
        store.recover()


def test_recover_refuses_a_gap_in_the_trials(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    store.write_trial(make_record(2))
    with pytest.raises(DataError, match="contiguous"):
        store.recover()


def test_recover_refuses_trials_of_an_iteration_before_its_update(store: TrialStore) -> None:
    for i in range(3):
        store.write_trial(make_record(i))
    with pytest.raises(DataError, match="only 0 updates"):
        store.recover()


def test_a_state_file_survives_a_round_trip(store: TrialStore) -> None:
    state = RunState(
        trials_done=3, updates_done=1, policy_version=4, next_start_pose=MANIFEST.nominal_start_pose
    )
    store.write_state(state)
    assert store.read_state() == state


def test_summaries_list_rewards_and_sources_without_images(store: TrialStore) -> None:
    store.write_trial(make_record(0, reward=0))
    store.write_trial(make_record(1, tripped=True))
    got = [(s.trial_index, s.reward, s.reward_source, s.safety_trips) for s in store.summaries()]
    assert got == [(0, 0, "sim", 0), (1, -1, "safety", 1)]


def test_a_state_file_that_is_not_json_is_a_data_error(store: TrialStore) -> None:
    (store.run_dir / "state.json").write_text("{not json")
    with pytest.raises(DataError, match="unreadable"):
        store.read_state()


def test_record_json_is_readable_by_people(store: TrialStore) -> None:
    store.write_trial(make_record(0))
    body = json.loads((store.trial_dir(0) / "record.json").read_text())["body"]
    assert (body["reward_source"], body["action"]["types"]) == ("sim", ["UNLOCK", "OPEN"])
