"""`owmm trials list|show RUN_DIR`: browse the trials an adaptation run recorded."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from agent.errors import DataError
from agent.loop.deploy import deployed_version, practice_scores
from agent.service.exits import EXIT_PERMANENT
from agent.trials import TrialRecord, TrialStore, TrialSummary, success_per_iteration


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser("trials", help="list or inspect recorded trials")
    actions = parser.add_subparsers(dest="trials_action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="one line per trial and success per iteration")
    listing.add_argument("run_dir", type=Path, help="the run folder (runs/<run_id>)")
    listing.set_defaults(func=run_list)
    show = actions.add_parser("show", help="every field of one trial")
    show.add_argument("run_dir", type=Path)
    show.add_argument("index", type=int, help="global trial index (as listed)")
    show.set_defaults(func=run_show)


def _open(run_dir: Path) -> TrialStore:
    if not TrialStore.exists(run_dir):
        raise DataError(f"{run_dir}: not a run folder (no manifest.json)")
    return TrialStore.open_existing(run_dir)


def run_list(args: argparse.Namespace) -> int:
    """One line per trial; a damaged trial is listed as such with the reason, never hiding the
    others. Exits 2 (on stderr, how many) when any record is damaged."""
    store = _open(args.run_dir)
    m = store.manifest
    try:
        state = store.read_state()
        progress = (
            f"{state.trials_done} trials and {state.updates_done} updates done, policy version "
            f"{state.policy_version}"
        )
        version = state.policy_version
    except DataError as err:
        progress, version = f"state.json damaged ({err})", None
    print(
        f"run {m.run_id}: object {m.object_id}, {m.iterations} x {m.rollouts_per_iteration} trials, "
        f"reward {m.reward_kind}, seed {m.seed}; {progress}"
    )
    print(f"{'trial':>5} {'iter':>4} {'roll':>4} {'reward':>6} {'source':<9} {'trips':>5} {'policy':>6} "
          f"{'time_s':>7}  types")  # fmt: skip
    damaged = store.damaged()
    summaries = []
    for index in store.trial_indices():
        if index in damaged:
            print(f"{index:>5} damaged: {damaged[index]}")
            continue
        s = store.summary(index)
        summaries.append(s)
        reward = _reward_text(s.reward)
        print(
            f"{s.trial_index:>5} {s.iteration + 1:>4} {s.rollout + 1:>4} {reward:>6} {s.reward_source:<9} "
            f"{s.safety_trips:>5} {s.policy_version:>6} {s.duration_s:>7.1f}  {_types_text(s)}"
        )
    problems = [f"{len(damaged)} damaged trial(s) of {len(store.trial_indices())}"] if damaged else []
    if version is None:
        problems.append("state.json damaged")
    try:
        refused = [u for u in store.updates() if u.refused is not None]
    except DataError as err:
        refused = []
        print(f"updates damaged: {err}")
        problems.append("an update record damaged")
    for u in refused:
        print(f"update after iteration {u.iteration + 1} refused, version {u.from_version} kept: {u.refused}")
    for iteration, (wins, rewarded) in sorted(success_per_iteration(summaries).items()):
        print(f"iteration {iteration + 1}: {wins}/{rewarded} opened ({100.0 * wins / rewarded:.0f} %)")
    scores = practice_scores(summaries)
    if scores and version is not None:
        per_version = ", ".join(f"v{v} {wins}/{rewarded}" for v, (wins, rewarded) in sorted(scores.items()))
        final = deployed_version(summaries, version, "final")
        best = deployed_version(summaries, version, "best_practised")
        print(f"opened per sampling policy version: {per_version}")
        print(f"hands on ([adapt] deploy): 'final' version {final}, 'best_practised' version {best}")
    if problems:
        print(f"owmm: {args.run_dir}: {', '.join(problems)}", file=sys.stderr)
        return EXIT_PERMANENT
    return 0


def run_show(args: argparse.Namespace) -> int:
    store = _open(args.run_dir)
    if args.index not in store.trial_indices():
        raise DataError(f"{args.run_dir}: no trial {args.index} (recorded: {len(store.trial_indices())})")
    r = store.load_trial(args.index)
    a, target = r.action, r.grasp_target
    lines = [
        f"trial {r.trial_index} of run {r.run_id} (iteration {r.iteration + 1}, rollout {r.rollout + 1})",
        f"folder          {store.trial_dir(r.trial_index)}",
        f"object          {r.object_id}",
        f"policy version  {r.policy_version}",
    ]
    if r.failure is not None:
        lines.append(f"failed          {r.failure.kind}: {r.failure.reason}")
    if a is not None:
        lines += [
            f"types           {' '.join(t.name for t in a.types)}",
            f"params          {', '.join(f'{p:+.3f}' for p in a.params)}",
            f"grasp offset    {', '.join(f'{g:+.3f}' for g in a.grasp_offset)}",
            f"log-probs       types {a.log_prob_types:.4f}, params {a.log_prob_params:.4f}",
        ]
    lines += [
        "grasp target    "
        + ("none" if target is None else f"p {target.p_base} n {target.n_base} ({target.source})"),
        f"reward          {_reward_text(r.reward)} from {r.reward_source} ({r.reward_reason})",
        f"safety events   {len(r.safety_events)}",
    ]
    lines[-1:-1] = [
        f"  corrected     {_reward_text(c.original)} -> {_reward_text(c.corrected)} from the {c.source} at "
        f"{time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(c.wall_time_ns * 1e-9))}"
        for c in r.corrections
    ]
    lines += [f"  - {e.reason} (joint {e.joint}, {e.value_a} A > {e.threshold_a} A)" for e in r.safety_events]
    lines.append(
        f"start pose      x {r.start_pose.x:+.3f} m, y {r.start_pose.y:+.3f} m, yaw {r.start_pose.yaw:+.3f}"
    )
    if r.reset is not None:
        e = r.reset.error
        lines.append(
            f"reset error     x {e.x:+.4f} m, y {e.y:+.4f} m, yaw {e.yaw:+.4f} rad (ok: {r.reset.ok})"
        )
        if r.reset.covariance:
            lines.append(f"reset cov       {', '.join(f'{c:.2e}' for c in r.reset.covariance)}")
    lines.append(_close_text(r))
    lines += [f"  - close trip: {e.reason}" for e in (r.close.safety_events if r.close else ())]
    lines.append(f"duration        {(r.ended_ns - r.started_ns) * 1e-9:.2f} s")
    lines += [f"  {t.phase:<16}{t.duration_s:.3f} s" for t in r.timings]
    lines += [f"note            {n}" for n in r.notes]
    lines += _bag_lines(store.run_dir, r.bags)
    print("\n".join(lines))
    return 0


def _types_text(s: TrialSummary) -> str:
    return f"(failed: {s.failure})" if s.failure is not None else " ".join(s.types)


def _close_text(r: TrialRecord) -> str:
    c = r.close
    if c is None:
        return "closed          not needed (nothing opened, nothing tripped)"
    asked = f", the operator asked {c.operator_requests} time(s)" if c.operator_requests else ""
    why = f": {c.detail}" if c.detail else ""
    by = {"scripted": "the scripted close", "operator": "the operator", "sim_reset": "the simulator's reset"}
    return f"closed          by {by[c.method]} in {c.duration_s:.1f} s{asked}{why}"


def _bag_lines(run_dir: Path, bags: tuple[str, ...]) -> list[str]:
    from agent.recorder.inspect import bag_topics  # noqa: PLC0415 (rosbags only when there is a bag)

    lines = [] if bags else ["bag             none (not recorded)"]
    for bag in bags:
        path = run_dir / bag  # an absolute path stays absolute
        lines.append(f"bag             {path}")
        try:
            lines += [f"  {t.topic:<42}{t.messages:>7}  {t.msgtype}" for t in bag_topics(path)]
        except DataError as err:
            lines.append(f"  {err}")
    return lines


def _reward_text(reward: int | None) -> str:
    return "none" if reward is None else {1: "+1", 0: "0", -1: "-1"}[reward]
