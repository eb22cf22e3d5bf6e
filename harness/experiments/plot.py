"""The PNG of the reproduction: success per iteration per category beside BC and the paper's figures."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

if TYPE_CHECKING:
    from harness.experiments.reproduce import ObjectResult

CATEGORY_NAMES = {"A": "lever", "B": "knob", "C": "revolute", "D": "drawer"}
PAPER_BC = 0.50  # system.md: average success over the 8 test objects, BC
PAPER_ADAPTED = 0.95  # after 5 x 5 adaptation with the human reward


def _rate(pairs: Sequence[tuple[int, int]]) -> float:
    return sum(p[0] for p in pairs) / max(1, sum(p[1] for p in pairs))


def plot_curves(
    results: Sequence[ObjectResult], path: Path, *, iterations: int, eval_label: str = "eval"
) -> Path:
    """Rollout success per iteration per category and overall, the evaluations at the right."""
    xs = list(range(1, iterations + 1))
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=120)
    for category in "ABCD":
        group = [r for r in results if r.category == category]
        if not group:
            continue
        ys = [100 * _rate([r.per_iteration[k - 1] for r in group]) for k in xs]
        ax.plot(xs, ys, marker="o", label=f"{category} ({CATEGORY_NAMES[category]})")
    mean = [100 * _rate([r.per_iteration[k - 1] for r in results]) for k in xs]
    ax.plot(xs, mean, marker="s", color="black", linewidth=2.5, label="all test objects")
    adapted = 100 * _rate([r.adapted_eval for r in results])
    bc = 100 * _rate([r.bc_eval for r in results])
    ax.scatter([iterations + 1], [adapted], marker="*", s=160, color="black", label=f"{eval_label} adapted")
    ax.scatter([iterations + 1], [bc], marker="x", s=80, color="grey", label=f"{eval_label} BC")
    ax.axhline(100 * PAPER_BC, color="tab:red", linestyle=":", label="paper BC (50 %)")
    ax.axhline(100 * PAPER_ADAPTED, color="tab:green", linestyle=":", label="paper adapted (95 %)")
    ax.set_xticks([*xs, iterations + 1], [*(str(x) for x in xs), "eval"])
    ax.set_xlabel("iteration (5 rollouts each; iteration 1 = BC policy)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-5, 105)
    ax.set_title("Adaptation on the 8 held-out simulated objects (sim oracle reward)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
