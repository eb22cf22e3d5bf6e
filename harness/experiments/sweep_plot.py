"""The PNG of a sweep: success per iteration per option with its interval, the evaluations of every
method beside it, and the per-seed paired differences against the baseline."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from harness.experiments.sweep_summary import ALL, Estimate, Summary


def _err(e: Estimate) -> tuple[float, float]:
    if e.low is None or e.high is None:
        return (0.0, 0.0)
    return (100 * (e.mean - e.low), 100 * (e.high - e.mean))


def plot_sweep(summary: Summary, path: Path) -> Path:
    """Left: each option's adaptation rollouts per iteration (mean over units, t interval), and each
    method's evaluation at the right. Right: per seed (and object set), b - a of every paired contrast
    over all categories, with the mean and its interval."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.8), dpi=110)
    level = f"{100 * summary.confidence:.0f} %"
    iterations = max((len(c) for c in summary.per_iteration.values()), default=0)
    for n, option in enumerate(summary.options):
        curve = summary.per_iteration.get(option, ())
        shift = 0.06 * (n - (len(summary.options) - 1) / 2)
        if curve:
            xs = [k + 1 + shift for k in range(len(curve))]
            errs = list(zip(*(_err(e) for e in curve), strict=True))
            left.errorbar(xs, [100 * e.mean for e in curve], yerr=errs, marker="o", capsize=3, label=option)
    evals = [r for r in summary.arms if r.category == ALL]
    for m, method in enumerate(summary.methods):
        for n, option in enumerate(summary.options):
            rows = [r for r in evals if r.option == option and r.method == method]
            if not rows:
                continue
            e = rows[0].estimate
            x = iterations + 1 + m + 0.08 * (n - (len(summary.options) - 1) / 2)
            errs = [[v] for v in _err(e)]
            left.errorbar([x], [100 * e.mean], yerr=errs, marker="s", color=f"C{n}", capsize=3, linestyle="")
    ticks = list(range(1, iterations + 1)) + [iterations + 1 + m for m in range(len(summary.methods))]
    labels = [str(k) for k in range(1, iterations + 1)] + [f"eval\n{m}" for m in summary.methods]
    left.set_xticks(ticks, labels, fontsize=7)
    left.set_xlabel("adaptation iteration (iteration 1 = BC's rollouts), then the greedy evaluations")
    left.set_ylabel("success (%)")
    left.set_ylim(-5, 105)
    left.set_title(f"success per option, mean over seed x object set, {level} t interval", fontsize=9)
    left.grid(alpha=0.3)
    if left.get_legend_handles_labels()[0]:
        left.legend(fontsize=7)
    contrasts = [c for c in summary.contrasts if c.category == ALL]
    for n, c in enumerate(contrasts):
        xs = [n + 0.25 * (j / max(1, len(c.diffs) - 1) - 0.5) for j in range(len(c.diffs))]
        right.scatter(xs, [100 * d[2] for d in c.diffs], s=18, alpha=0.7, color=f"C{n % 10}")
        right.errorbar([n + 0.35], [100 * c.estimate.mean], yerr=[[v] for v in _err(c.estimate)], marker="D",
                       color="black", capsize=4)  # fmt: skip
    right.axhline(0.0, color="grey", linewidth=1)
    right.set_xticks(range(len(contrasts)), [f"{c.b} - {c.a}\n[{c.of}]" for c in contrasts], fontsize=7)
    right.set_ylabel("paired difference (percentage points)")
    right.set_title("per seed (dots) and mean with its interval (diamond)", fontsize=9)
    right.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
