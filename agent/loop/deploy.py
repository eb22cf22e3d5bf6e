"""Which policy version an adaptation run hands on: the last one, or the one that practised best.

The loop's last update is made on the last iteration's batch whatever that batch held. After an
iteration of zeros it is the BC term alone, at Adam's full step, and it can undo what earlier
iterations learnt (B1 at seed 3 on the harness: 4 of 5 rollouts opened in iteration 3, none in
iteration 5, and the final version opened none of its evaluation trials).

Measured on the harness (`owmm --config harness/experiments/perception.toml experiment reproduce
--seed S`, the default online update; each run's handed-on version evaluated greedily, 5 trials per
object, mean over the 8 test objects), `"best_practised"` against `"final"`:

| seeds                                         | best_practised | final  | objects better / worse |
|-----------------------------------------------|----------------|--------|------------------------|
| 0-19 (the rule was made after reading them)   | 90.8 %         | 88.1 % | 9 / 4 of 76 changed    |
| 20-27 (fresh demos and BC, held out)          | 86.2 %         | 87.5 % | 3 / 3 of 28 changed    |

The rule for a new default, fixed before seeds 20-27 were run, asked for at least the final
version's mean there; it fell short, so `"final"` stays the default. Rollouts sample while the
evaluation is greedy, and 5 rollouts say little about a version's mean: B1's version 2 at seed 3
opened 4 of 5 rollouts and 0 of 5 greedy trials (its mean turn was +0.2; the samples that opened
turned the other way).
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
