"""The open-world figures of one or more reproduction folders (issue 19's protocol, docs/experiments.md):
BC and adapted success per seed, per category, push doors and reversed turns on their own, runs that
stopped, and the trials to each object's first success.

Run: `python -m harness.experiments.openworld_report OUT [OUT ...]` (each OUT an `experiment reproduce`
folder whose test objects are open-world ones).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agent.trials import TrialStore, first_success_trial
from harness.catalogue import get_object
from harness.experiments.reproduce import adapt_run_dir


def _rate(wins: int, n: int) -> str:
    return f"{wins}/{n} ({100 * wins / n:.0f} %)" if n else "-"


def first_success(run_dir: Path) -> int | None:
    """`first_success_trial` of the run in `run_dir` (results from before that field were written lack
    it); None without a run there."""
    if not (run_dir / "manifest.json").exists():
        return None
    return first_success_trial(TrialStore.open_existing(run_dir).summaries())


def report(outs: Sequence[Path]) -> str:
    lines: list[str] = []
    groups: dict[str, list[tuple[int, int, int, int]]] = {}
    firsts: list[float] = []
    stopped = 0
    for out in outs:
        body = json.loads((out / "results.json").read_text())
        bc_w = bc_n = ad_w = ad_n = 0
        block: list[str] = []
        trials = int(body.get("settings", {}).get("eval_trials", 5))
        for obj in body["objects"]:
            spec = get_object(obj["object_id"])
            bc, ad = obj["bc_eval"], obj["adapted_eval"]
            if obj["error"] is not None:  # a run that stopped fails its evaluation (docs/experiments.md),
                bc = bc if bc[1] else (0, trials)  # BC's too when it stopped there
                ad = (0, trials)
            stopped += obj["error"] is not None
            keys = ["all", spec.category]
            if spec.category in ("A", "B", "C") and spec.opens == "push":
                keys.append("push doors")
            if spec.turn == "ccw":
                keys.append("reversed (ccw) turns")
            for key in keys:
                groups.setdefault(key, []).append((bc[0], bc[1], ad[0], ad[1]))
            bc_w, bc_n, ad_w, ad_n = bc_w + bc[0], bc_n + bc[1], ad_w + ad[0], ad_n + ad[1]
            first = first_success(adapt_run_dir(out, obj["object_id"]))
            firsts.append(np.inf if first is None else float(first))
            block.append(
                f"  {obj['object_id']}: BC {bc[0]}/{bc[1]}, adapted {ad[0]}/{ad[1]},"
                f" first success at trial {first or 'none'}"
                + (f", stopped: {obj['error']}" if obj["error"] else "")
            )
        lines += [f"{out}: BC {_rate(bc_w, bc_n)} -> adapted {_rate(ad_w, ad_n)}", *block]
    lines.append("group: BC -> adapted (greedy evaluations)")
    for key in ("all", "A", "B", "C", "D", "push doors", "reversed (ccw) turns"):
        rows = groups.get(key, [])
        sums = [sum(r[i] for r in rows) for i in range(4)]
        lines.append(f"  {key}: BC {_rate(sums[0], sums[1])} -> adapted {_rate(sums[2], sums[3])}")
    if firsts:
        ranked = sorted(firsts)
        never = sum(np.isinf(ranked))

        def rank(q: float) -> float:  # nearest rank: a run that never succeeded counts as infinitely late
            return ranked[max(0, int(np.ceil(q * len(ranked))) - 1)]

        lines.append(
            f"trials to the first success: median {rank(0.5):g}, p90 {rank(0.9):g}"
            f" (inf: never, {never} of {len(ranked)})"
        )
    lines.append(f"runs that stopped: {stopped}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print(__doc__, file=sys.stderr)
        return 2
    print(report([Path(a) for a in args]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
