""" "Correct the last reward": accepted only for the last committed trial before the update that uses
it, recorded in the trial record as a correction (the original kept), and learnt from by that update."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import pytest

from agent.errors import DataError
from agent.loop import LoopProgress
from agent.loop.corrections import RewardCorrections
from agent.taps import Tap
from agent.trials import RewardCorrection, TrialRecord, TrialStore
from tests.loop.fakes import Rig
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit


@pytest.fixture
def store(tmp_path: Path) -> TrialStore:
    return TrialStore.create(tmp_path / "run-test", MANIFEST)


def _committed(store: TrialStore, *records: TrialRecord) -> RewardCorrections:
    mailbox = RewardCorrections()
    for record in records:
        store.write_trial(record)
        mailbox.offer(record.trial_index, record.reward)
    return mailbox


def test_a_correction_rewrites_the_record_and_keeps_the_original(store: TrialStore) -> None:
    store.write_trial(make_record(0, reward=1))
    record = store.correct_reward(0, 0, wall_time_ns=123, source="console")
    loaded = store.load_trial(0)
    assert loaded.reward == 0 == record.reward
    assert loaded.corrections == (
        RewardCorrection(original=1, corrected=0, wall_time_ns=123, source="console"),
    )
    assert loaded.reward_source == "sim"  # who gave the original stays on the record
    assert store.summary(0).reward == 0
    store.check_trial(0)  # the rewritten record still matches its images' checksums


def test_a_record_without_corrections_is_written_and_read_as_before(store: TrialStore) -> None:
    folder = store.write_trial(make_record(0))
    assert "corrections" not in json.loads((folder / "record.json").read_text())["body"]
    assert store.load_trial(0).corrections == ()


def test_a_tripped_or_failed_trial_refuses_a_correction(store: TrialStore) -> None:
    store.write_trial(make_record(0, tripped=True))
    with pytest.raises(DataError, match="safety trip"):
        store.correct_reward(0, 1, wall_time_ns=1, source="console")
    assert store.load_trial(0).reward == -1


def test_a_correction_cut_short_leaves_the_old_record_and_resume_removes_its_temp(store: TrialStore) -> None:
    folder = store.write_trial(make_record(0))
    (folder / ".record.json.abc.tmp").write_bytes(b'{"half": ')
    store.recover()
    assert not (folder / ".record.json.abc.tmp").exists()
    assert store.load_trial(0).reward == 1


def test_the_last_trial_is_corrected_when_the_loop_drains(store: TrialStore) -> None:
    mailbox = _committed(store, make_record(0, reward=1))
    result = mailbox.submit(0, -1, wait_s=0.0)  # the loop has not drained yet
    assert result.status == "queued"
    assert store.load_trial(0).reward == 1  # the HTTP thread changed nothing
    mailbox.drain(store)
    now, last = mailbox.view()
    assert last is not None
    assert (last.status, last.original, last.corrected) == ("applied", 1, -1)
    assert now is not None
    assert (now.trial_index, now.reward) == (0, -1)
    assert store.load_trial(0).corrections[0].original == 1


def test_only_the_last_trial_may_be_corrected(store: TrialStore) -> None:
    mailbox = _committed(store, make_record(0), make_record(1))
    result = mailbox.submit(0, 0, wait_s=0.0)
    assert result.status == "refused"
    assert "only the last trial (2)" in result.message
    assert mailbox.submit(2, 0, wait_s=0.0).status == "refused"  # not committed yet


def test_once_the_update_builds_its_batch_a_correction_is_refused(store: TrialStore) -> None:
    mailbox = _committed(store, make_record(0), make_record(1))
    queued = mailbox.submit(1, 0, wait_s=0.0)
    mailbox.seal(store)  # the update: what waited is applied first
    assert queued.status == "queued"
    assert store.load_trial(1).reward == 0
    late = mailbox.submit(1, 1, wait_s=0.0)
    assert late.status == "refused"
    assert "an update has used" in late.message
    assert store.load_trial(1).reward == 0


def test_a_request_the_run_never_applied_is_refused_when_it_ends(store: TrialStore) -> None:
    mailbox = _committed(store, make_record(0))
    mailbox.submit(0, 0, wait_s=0.0)
    mailbox.end()
    _, last = mailbox.view()
    assert last is not None
    assert last.status == "refused"
    assert "run ended" in last.message
    assert store.load_trial(0).reward == 1


def test_a_reward_outside_minus_one_to_one_is_refused(store: TrialStore) -> None:
    mailbox = _committed(store, make_record(0))
    assert mailbox.submit(0, 2, wait_s=0.0).status == "refused"


def test_the_update_learns_from_the_corrected_reward_and_later_corrections_are_refused(
    tmp_path: Path,
) -> None:
    rig = Rig(tmp_path / "run", iterations=2, rollouts=2)
    mailbox = RewardCorrections()
    rig.loop.corrections = mailbox
    learnt: list[list[tuple[int, int | None]]] = []
    update = rig.policy.update

    def recording_update(trials: list[TrialRecord]) -> int:
        learnt.append([(t.trial_index, t.reward) for t in trials])
        return update(trials)

    rig.policy.update = recording_update  # type: ignore[method-assign,assignment]
    answers: list[str] = []

    def progressed(p: LoopProgress) -> None:
        if p.trial_number == 2:  # the last rollout of iteration 1: its update comes next
            flipped = 0 if p.reward == 1 else 1
            answers.append(mailbox.submit(1, flipped, wait_s=0.0).status)
        if p.trial_number == 3:  # the update of iteration 1 has used trial 2
            answers.append(mailbox.submit(1, 1, wait_s=0.0).status)

    rig.loop.on_progress = progressed
    rig.loop.run()
    assert answers == ["queued", "refused"]
    corrected = rig.store.load_trial(1)
    (correction,) = corrected.corrections
    assert learnt[0][1] == (1, correction.corrected)
    assert correction.original != correction.corrected
    assert correction.source == "console"


class _Answers(Tap):
    def __init__(self) -> None:
        self.answers: list[Mapping[str, object]] = []

    def event(self, stamp_ns: int, kind: str, payload: Mapping[str, object]) -> None:
        if kind == "reward_answer":
            self.answers.append(payload)


def test_each_reward_answer_is_told_to_the_taps_before_the_record(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run", iterations=1, rollouts=2, reward="terminal")
    rig.answers.write("1\n0\n")
    rig.answers.seek(0)
    tap = _Answers()
    rig.robot.taps.add(tap)
    rig.loop.run()
    opened = [(a["value"], a["source"]) for a in tap.answers if a["question"] == "opened"]
    assert opened == [(1, "terminal"), (0, "terminal")]


def test_a_tripped_trial_is_offered_as_not_correctable_and_refused_at_once(store: TrialStore) -> None:
    store.write_trial(make_record(0, tripped=True))
    mailbox = RewardCorrections()
    mailbox.offer(0, -1, refusal="it had a safety trip; its -1 is the safety rule's")
    result = mailbox.submit(0, 1, wait_s=0.0)
    assert result.status == "refused"
    assert "safety trip" in result.message
    assert store.load_trial(0).reward == -1


def test_a_correction_the_disk_refuses_leaves_the_record_and_the_run_alone(
    store: TrialStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    mailbox = _committed(store, make_record(0))
    mailbox.submit(0, 0, wait_s=0.0)

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("agent.trials.store.atomic_write_bytes", full)
    mailbox.drain(store)  # does not raise into the loop
    _, last = mailbox.view()
    assert last is not None
    assert last.status == "refused"
    assert "No space left" in last.message
    assert store.load_trial(0).reward == 1
