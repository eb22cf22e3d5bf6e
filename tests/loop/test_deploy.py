"""Which version a run hands on: the rule as a pure function, then through the loop on fakes."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.loop import LoopConfig
from agent.loop.deploy import deployed_version, practice_scores
from agent.trials.record import TrialSummary
from tests.loop.fakes import Rig

pytestmark = pytest.mark.unit


def _trials(*iterations: tuple[int, list[int | None]]) -> list[TrialSummary]:
    """(policy version, rewards of its rollouts) per iteration -> the run's trial summaries."""
    out: list[TrialSummary] = []
    for k, (version, rewards) in enumerate(iterations):
        for r, reward in enumerate(rewards):
            out.append(
                TrialSummary(len(out), k, r, "door", reward, "sim", int(reward == -1), version, (), 1.0)
            )
    return out


# B1 at seed 3 on the harness: iteration 3 opened 4 of 5, iteration 5 none (the final version opened none).
DRIFTED = _trials((0, [1, 0, 0, 0, 0]), (1, [1, 0, 0, 0, 0]), (2, [1, 1, 1, 1, 0]), (3, [1, 1, 0, 0, 0]),
                  (4, [0, 0, 0, 0, 0]))  # fmt: skip


def test_practice_scores_count_rewarded_trials_per_sampling_version() -> None:
    trials = _trials((0, [1, 0, None]), (1, [-1, 1, 1]))
    assert practice_scores(trials) == {0: (1, 2), 1: (2, 3)}


def test_final_hands_on_the_last_version_whatever_the_practice() -> None:
    assert deployed_version(DRIFTED, 5, "final") == 5


def test_best_practised_goes_back_to_the_version_that_opened_most() -> None:
    assert deployed_version(DRIFTED, 5, "best_practised") == 2


def test_best_practised_keeps_the_final_version_when_the_last_batch_was_the_best() -> None:
    # A1 at seed 3: 0 1 4 1 4 of 5; the final update learnt from a batch as good as any.
    trials = _trials((0, [0] * 5), (1, [1, 0, 0, 0, 0]), (2, [1, 1, 1, 1, 0]), (3, [1, 0, 0, 0, 0]),
                     (4, [1, 1, 1, 1, 0]))  # fmt: skip
    assert deployed_version(trials, 5, "best_practised") == 5


def test_best_practised_takes_the_latest_of_tied_versions_and_compares_rates() -> None:
    # v1 and v2 both open 2 of 3 rewarded (v2's third trial got no reward: 2/2 beats 2/3); v3 1 of 3.
    trials = _trials((0, [1, 0, 0]), (1, [1, 1, 0]), (2, [1, 1, None]), (3, [1, 0, -1]))
    assert deployed_version(trials, 4, "best_practised") == 2
    tied = _trials((0, [1, 0, 0]), (1, [1, 1, 0]), (2, [1, 0, 1]), (3, [0, 0, 0]))
    assert deployed_version(tied, 4, "best_practised") == 2


def test_a_run_without_rewards_hands_on_its_final_version() -> None:
    assert deployed_version(_trials((0, [None, None])), 0, "best_practised") == 0
    assert deployed_version([], 0, "best_practised") == 0


def test_the_rule_is_validated_on_construction() -> None:
    with pytest.raises(ValueError, match="deploy"):
        LoopConfig(deploy="best")  # type: ignore[arg-type]


@pytest.mark.parametrize(("deploy", "expected"), [("final", 2), ("best_practised", 0)])
def test_the_loop_summary_names_the_version_its_rule_hands_on(
    tmp_path: Path, deploy: str, expected: int
) -> None:
    rig = Rig(tmp_path / "run", iterations=2, rollouts=3, reward="terminal", deploy=deploy)  # type: ignore[arg-type]
    rig.answers.write("1\n1\n0\n0\n0\n1\n")  # version 0 opens 2 of 3, version 1 opens 1 of 3
    rig.answers.seek(0)
    summary = rig.loop.run()
    assert [s.policy_version for s in rig.store.summaries()] == [0, 0, 0, 1, 1, 1]
    assert (summary.policy_version, summary.deployed_version) == (2, expected)
