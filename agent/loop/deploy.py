"""Which policy version an adaptation run hands on: the last one, or the one that practised best.

The last update can undo what earlier iterations learnt, and the version it writes has no rollouts of
its own. After an iteration of zeros its batch holds no success of that iteration: with `update_batch =
"iteration"` the update is the BC term alone, at Adam's full step; the default `"successes"` batch still
holds the run's earlier successes. How `"best_practised"` did against `"final"` (the default) is in
docs/experiments.md.
"""

from __future__ import annotations

from collections.abc import Iterable
from fractions import Fraction
from typing import Literal

from agent.trials.record import TrialSummary, success_by

DeployRule = Literal["final", "best_practised"]


def practice_scores(summaries: Iterable[TrialSummary]) -> dict[int, tuple[int, int]]:
    """policy version -> (successes, rewarded trials) over the trials that version sampled."""
    return success_by(summaries, lambda s: s.policy_version)


def deployed_version(summaries: Iterable[TrialSummary], final_version: int, rule: DeployRule) -> int:
    """The version to hand on after a run.

    `"final"` (the paper): the version after the last update. `"best_practised"`: the final version,
    unless an earlier version's rollouts opened strictly more often than those of the last version
    that practised; then that earlier version (the latest of those tied at the best rate). The final
    version itself has no rollouts: it is trusted when the batch it learnt from was the best so far.
    """
    if rule == "final":
        return final_version
    ordered = sorted(summaries, key=lambda s: s.trial_index)
    scores = practice_scores(ordered)
    if not scores:
        return final_version
    rate = {v: Fraction(wins, rewarded) for v, (wins, rewarded) in scores.items()}
    last = next(s.policy_version for s in reversed(ordered) if s.reward is not None)
    best = max(rate, key=lambda v: (rate[v], v))  # versions only grow: the highest is the latest
    return best if rate[best] > rate[last] else final_version
