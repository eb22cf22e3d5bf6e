"""The summary of a sweep (`owmm experiment sweep`), as pure functions of its cells' results.

The unit of replication is one (seed, object set): its success under a method is the pooled success of
that method's evaluation trials over the set's objects (of one category, for the category rows). Means
are over units, with the standard error of the mean and a two-sided Student-t interval
(`mean ± t_{n-1} · se`; no interval for a single unit). Paired comparisons take, for each unit that
both sides ran, the difference of the two successes (same seed, same object set, so the same objects,
start poses and demonstrations), and give the same t estimate of the mean difference:
- between options, for each method, against the first option named (the baseline);
- between methods within each option, against the first method of that option (BC when it ran).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from scipy.special import stdtrit

Pair = tuple[int, int]  # (successes, trials)
CATEGORIES = ("A", "B", "C", "D")
ALL = "all"


@dataclass(frozen=True, kw_only=True)
class ObjectOutcome:
    object_id: str
    category: str
    evals: Mapping[str, Pair]  # method -> (successes, trials) of its evaluation
    per_iteration: tuple[Pair, ...] = ()  # adaptation rollouts' (successes, rewarded) per iteration
    error: str | None = None


@dataclass(frozen=True, kw_only=True)
class CellResult:
    seed: int
    object_set: str
    option: str
    objects: tuple[ObjectOutcome, ...]

    @property
    def unit(self) -> tuple[int, str]:
        return (self.seed, self.object_set)


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """Mean of `n` values with its standard error and t interval (None where n < 2)."""

    n: int
    mean: float
    se: float | None
    low: float | None
    high: float | None


@dataclass(frozen=True, kw_only=True)
class ArmRow:
    option: str
    method: str
    category: str
    estimate: Estimate
    pooled: Pair


@dataclass(frozen=True, kw_only=True)
class ContrastRow:
    """`b - a` on paired units: `kind` "option" (a, b options; `of` the method) or "method" (a, b
    methods; `of` the option)."""

    kind: str
    a: str
    b: str
    of: str
    category: str
    estimate: Estimate
    diffs: tuple[tuple[int, str, float], ...]  # (seed, object set, b - a) per unit


@dataclass(frozen=True, kw_only=True)
class Summary:
    confidence: float
    options: tuple[str, ...]
    methods: tuple[str, ...]
    arms: tuple[ArmRow, ...] = ()
    contrasts: tuple[ContrastRow, ...] = ()
    per_iteration: Mapping[str, tuple[Estimate, ...]] = field(default_factory=dict)


def estimate(values: Sequence[float], confidence: float = 0.95) -> Estimate:
    """Mean, standard error (sample sd / sqrt n) and the two-sided Student-t interval."""
    if not values:
        raise ValueError("estimate of no values")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence!r}: expected 0 < c < 1")
    n = len(values)
    mean = math.fsum(values) / n
    if n < 2:
        return Estimate(n=n, mean=mean, se=None, low=None, high=None)
    var = math.fsum((v - mean) ** 2 for v in values) / (n - 1)
    se = math.sqrt(var / n)
    half = float(stdtrit(n - 1, 0.5 + confidence / 2.0)) * se
    return Estimate(n=n, mean=mean, se=se, low=mean - half, high=mean + half)


def pooled(pairs: Iterable[Pair]) -> Pair:
    pairs = list(pairs)
    return (sum(p[0] for p in pairs), sum(p[1] for p in pairs))


def unit_success(cell: CellResult, method: str, category: str = ALL) -> Pair | None:
    """The cell's pooled (successes, trials) under `method` on its objects of `category`; None when the
    cell has no such trials."""
    pairs = [o.evals[method] for o in cell.objects if method in o.evals and category in (ALL, o.category)]
    got = pooled(pairs)
    return got if got[1] > 0 else None


def _rates(
    cells: Iterable[CellResult], option: str, method: str, category: str
) -> dict[tuple[int, str], Pair]:
    out: dict[tuple[int, str], Pair] = {}
    for cell in cells:
        if cell.option != option:
            continue
        got = unit_success(cell, method, category)
        if got is not None:
            out[cell.unit] = got
    return out


def paired(
    a: Mapping[tuple[int, str], Pair], b: Mapping[tuple[int, str], Pair], confidence: float
) -> tuple[Estimate, tuple[tuple[int, str, float], ...]] | None:
    """The t estimate of mean(b - a) over the units both have, and the differences; None if none."""
    units = sorted(a.keys() & b.keys())
    if not units:
        return None
    diffs = tuple((u[0], u[1], b[u][0] / b[u][1] - a[u][0] / a[u][1]) for u in units)
    return estimate([d[2] for d in diffs], confidence), diffs


def summarise(
    cells: Sequence[CellResult],
    *,
    options: Sequence[str],
    methods: Sequence[str] | None = None,
    confidence: float = 0.95,
) -> Summary:
    """Every arm (option x method x category) and every paired contrast, in `options` order."""
    if methods is None:
        seen: dict[str, None] = {}
        for cell in cells:
            for o in cell.objects:
                seen.update(dict.fromkeys(o.evals))
        methods = list(seen)
    categories = (ALL, *(c for c in CATEGORIES if any(o.category == c for x in cells for o in x.objects)))
    arms: list[ArmRow] = []
    contrasts: list[ContrastRow] = []
    rates: dict[tuple[str, str, str], dict[tuple[int, str], Pair]] = {}
    for option in options:
        for method in methods:
            for category in categories:
                got = _rates(cells, option, method, category)
                if not got:
                    continue
                rates[(option, method, category)] = got
                values = [s / n for s, n in got.values()]
                arms.append(
                    ArmRow(
                        option=option,
                        method=method,
                        category=category,
                        estimate=estimate(values, confidence),
                        pooled=pooled(got.values()),
                    )
                )

    def contrast(*, kind: str, a: str, b: str, of: str, category: str, ra: Any, rb: Any) -> None:
        if ra is None or rb is None:
            return
        got = paired(ra, rb, confidence)
        if got is not None:
            contrasts.append(
                ContrastRow(kind=kind, a=a, b=b, of=of, category=category, estimate=got[0], diffs=got[1])
            )

    for method in methods:
        for other in options[1:]:
            for category in categories:
                contrast(
                    kind="option",
                    a=options[0],
                    b=other,
                    of=method,
                    category=category,
                    ra=rates.get((options[0], method, category)),
                    rb=rates.get((other, method, category)),
                )
    for option in options:
        ran = [m for m in methods if (option, m, ALL) in rates]
        for other in ran[1:]:
            for category in categories:
                contrast(
                    kind="method",
                    a=ran[0],
                    b=other,
                    of=option,
                    category=category,
                    ra=rates.get((option, ran[0], category)),
                    rb=rates.get((option, other, category)),
                )
    return Summary(
        confidence=confidence,
        options=tuple(options),
        methods=tuple(methods),
        arms=tuple(arms),
        contrasts=tuple(contrasts),
        per_iteration={o: iteration_curve(cells, o, confidence) for o in options},
    )


def iteration_curve(
    cells: Sequence[CellResult], option: str, confidence: float = 0.95
) -> tuple[Estimate, ...]:
    """Per adaptation iteration, the estimate over units of that iteration's rollout success."""
    per_unit = [c for c in cells if c.option == option and any(o.per_iteration for o in c.objects)]
    if not per_unit:
        return ()
    iterations = max(len(o.per_iteration) for c in per_unit for o in c.objects)
    curve: list[Estimate] = []
    for k in range(iterations):
        values = []
        for cell in per_unit:
            wins, n = pooled(o.per_iteration[k] for o in cell.objects if len(o.per_iteration) > k)
            if n:
                values.append(wins / n)
        if values:
            curve.append(estimate(values, confidence))
    return tuple(curve)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _interval(e: Estimate) -> str:
    return "n/a (n=1)" if e.low is None else f"[{_pct(e.low)}, {_pct(e.high)}]"


def format_summary(summary: Summary) -> str:
    """The plain-text summary (README's "The summary"): arms, then paired contrasts, in percent."""
    level = f"{100 * summary.confidence:.0f}%"
    ci = level + " CI (t)"
    head = f"{'option':<14}{'method':<12}{'cat':<5}{'units':>6}{'mean %':>8}{'se':>7}  {ci:<18}pooled"
    lines = ["success per option and method (mean over units = seed x object set)", head]
    for r in summary.arms:
        e = r.estimate
        lines.append(
            f"{r.option:<14}{r.method:<12}{r.category:<5}{e.n:>6}{_pct(e.mean):>8}{_pct(e.se):>7}  "
            f"{_interval(e):<18}{r.pooled[0]}/{r.pooled[1]}"
        )
    lines += ["", "paired differences (b - a, same seed and object set), percentage points"]
    lines.append(f"{'b - a':<40}{'cat':<5}{'pairs':>6}{'mean':>8}{'se':>7}  {level + ' CI (t)':<18}")
    for c in summary.contrasts:
        e = c.estimate
        name = f"{c.b} - {c.a} [{c.of}]"
        lines.append(f"{name:<40}{c.category:<5}{e.n:>6}{_pct(e.mean):>8}{_pct(e.se):>7}  {_interval(e):<18}")
    return "\n".join(lines)


def summary_record(summary: Summary) -> dict[str, Any]:
    """The summary as plain JSON values (summary.json)."""

    def est(e: Estimate) -> dict[str, Any]:
        return {"n": e.n, "mean": e.mean, "se": e.se, "low": e.low, "high": e.high}

    return {
        "confidence": summary.confidence,
        "interval": "student-t",
        "options": list(summary.options),
        "methods": list(summary.methods),
        "arms": [
            {
                "option": r.option,
                "method": r.method,
                "category": r.category,
                **est(r.estimate),
                "pooled": r.pooled,
            }
            for r in summary.arms
        ],
        "contrasts": [
            {
                "kind": c.kind,
                "a": c.a,
                "b": c.b,
                "of": c.of,
                "category": c.category,
                **est(c.estimate),
                "diffs": [list(d) for d in c.diffs],
            }
            for c in summary.contrasts
        ],
        "per_iteration": {o: [est(e) for e in curve] for o, curve in summary.per_iteration.items()},
    }


def cell_from_record(body: Mapping[str, Any]) -> CellResult:
    """A cell's result file (cells/<id>.json) back as a `CellResult`."""
    return CellResult(
        seed=int(body["seed"]),
        object_set=str(body["object_set"]),
        option=str(body["option"]),
        objects=tuple(
            ObjectOutcome(
                object_id=o["object_id"],
                category=o["category"],
                evals={m: (int(p[0]), int(p[1])) for m, p in o["evals"].items()},
                per_iteration=tuple((int(p[0]), int(p[1])) for p in o.get("per_iteration", ())),
                error=o.get("error"),
            )
            for o in body["objects"]
        ),
    )
