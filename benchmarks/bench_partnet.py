"""Real PartNet-Mobility objects in the harness, per usable joint: load time, sim/wall factor, the
expert's success over N seeds with its safety trips (joint, current), the same expert with its pull
sized to the success threshold instead of wide open (a diagnostic), and perception's handle error
against the privileged target on the start frame (`harness/experiments/perception.toml`, the
depth-plane segmenter), at the ready pose and at issue 19's look pose; why a joint cannot be used.
Last, the largest object's (most mesh faces) load and stepping rate in bare pybullet.

Reads `OWMM_PARTNET_DIR` (a folder of `<Category>/<id>/` object folders), by default the shared
development set `../shared/assets/partnet-mobility` beside the project; skips with a message when
it is absent. `OWMM_PARTNET_SEEDS` sets the seeds per joint (default 3; docs/experiments.md: 20).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import numpy as np
import pybullet as p

from agent.config import AgentConfig
from agent.primitives import PrimitiveConfig
from benchmarks.bench_sim_grasp import FrameResult, measure_frame, perception_config
from harness.backend import open_sim_robot
from harness.catalogue import get_object
from harness.expert import TrialOutcome, expert_action, run_trial
from harness.object_sets import PARTNET_DIR_ENV
from harness.partnet import PartNetError, PartNetOptions, _scaled_urdf, load_partnet
from harness.world import WorldConfig

DEFAULT_DIR = Path(__file__).resolve().parents[2] / "shared" / "assets" / "partnet-mobility"
LOOK_POSITION = (0.2, -0.3, 0.05)  # issue 19's look pose (docs/experiments.md)


def _links(folder: Path) -> list[str]:
    text = (folder / "semantics.txt").read_text() if (folder / "semantics.txt").is_file() else ""
    return [
        line.split()[0]
        for line in text.splitlines()
        if len(line.split()) >= 2 and line.split()[1] != "heavy" and line.split()[1] != "static"
    ]


def _faces(folder: Path) -> int:
    return sum(
        sum(1 for line in f.open() if line.startswith("f ")) for f in (folder / "textured_objs").glob("*.obj")
    )


def _trips(outcomes: list[TrialOutcome]) -> str:
    """'joint J: n (max |I| A)' per tripping joint."""
    by_joint: dict[int | None, list[float]] = {}
    for o in outcomes:
        if o.safety_event is not None:
            by_joint.setdefault(o.safety_event.joint, []).append(abs(o.safety_event.value_a or 0.0))
    return (
        ", ".join(f"joint {j}: {len(v)} (max {max(v):.2f} A)" for j, v in sorted(by_joint.items(), key=str))
        or "-"
    )


def _expert(name: str, seeds: int, *, wide_open: bool) -> tuple[list[TrialOutcome], float, float, float]:
    """Outcomes, mean world build time, summed sim time and summed wall time of the trials."""
    spec = get_object(name)
    cfg = PrimitiveConfig()
    outcomes = []
    sim_s = wall_s = build_s = 0.0
    for seed in range(seeds):
        t0 = time.perf_counter()
        robot = open_sim_robot(object_id=name, seed=seed)
        build_s += time.perf_counter() - t0
        with robot:
            action = expert_action(spec, cfg, np.random.default_rng(seed), wide_open=wide_open)
            t1 = time.perf_counter()
            outcome = run_trial(robot, action)
            wall_s += time.perf_counter() - t1
        sim_s += outcome.sim_time_s
        outcomes.append(outcome)
    return outcomes, build_s / seeds, sim_s, wall_s


def _perception(name: str, seeds: int, config: AgentConfig) -> str:
    results: list[FrameResult] = [measure_frame(name, seed, config) for seed in range(seeds)]
    counts = Counter(r.outcome for r in results)
    errs = np.array([r.handle_mm for r in results if r.outcome != "refused"])
    err = f"median {np.median(errs):.0f} mm, max {errs.max():.0f} mm" if errs.size else "no target"
    return f"{counts['found']}/{counts['wrong']}/{counts['refused']} ({err})"


def _bare_pybullet(folder: Path) -> str:
    """Load the object's URDF at the dataset's scale (no handle search, no robot) and step it alone."""
    root = ET.parse(folder / "mobility.urdf").getroot()
    dt = 1.0 / WorldConfig().physics_hz
    cid = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory(prefix="owmm-bench-partnet-") as tmp:
            path = Path(tmp) / "bare.urdf"
            path.write_text(_scaled_urdf(root, folder, 1.0, {}))
            t0 = time.perf_counter()
            p.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
            load_s = time.perf_counter() - t0
        p.setTimeStep(dt, physicsClientId=cid)
        steps = 1200
        t1 = time.perf_counter()
        for _ in range(steps):
            p.stepSimulation(physicsClientId=cid)
        factor = steps * dt / (time.perf_counter() - t1)
    finally:
        p.disconnect(physicsClientId=cid)
    return f"bare pybullet load {load_s:.2f} s, object alone steps at {factor:.0f} x real time"


def main() -> None:
    root = Path(os.environ.get(PARTNET_DIR_ENV, str(DEFAULT_DIR)))
    seeds = int(os.environ.get("OWMM_PARTNET_SEEDS", "3"))
    folders = sorted(d.parent for d in root.glob("*/*/mobility.urdf")) if root.is_dir() else []
    if not folders:
        print(f"SKIPPED: no PartNet-Mobility objects under {root} (set OWMM_PARTNET_DIR)")
        return
    ready = perception_config()
    look = dataclasses.replace(
        ready, primitives=dataclasses.replace(ready.primitives, look_position=LOOK_POSITION)
    )
    print(
        f"{seeds} seeds per joint; perception: found (within 5 cm) / another blob / refused,"
        " error over the targets it gave"
    )
    for folder in folders:
        print(f"{folder.relative_to(root)}: {_faces(folder)} mesh faces")
        for link in _links(folder):
            label = f"  {link}"
            start = time.perf_counter()
            try:
                load_partnet(folder, PartNetOptions(link=link))
            except PartNetError as err:
                print(f"{label}: unusable: {str(err).split(': ', 1)[-1]}", flush=True)
                continue
            load = time.perf_counter() - start
            name = f"partnet:{folder}:{link}"
            spec = get_object(name)
            outcomes, build_s, sim_s, wall_s = _expert(name, seeds, wide_open=True)
            narrow, _, _, _ = _expert(name, seeds, wide_open=False)
            openings = [o.opening for o in outcomes]
            print(
                f"{label}: category {spec.category}, handle at {spec.handle_height:.2f} m, standoff "
                f"{spec.handle_standoff * 100:.1f} cm, {spec.handle_length * 100:.0f} cm long;"
                f" load {load:.2f} s, world {build_s:.2f} s, sim/wall {sim_s / wall_s:.1f}\n"
                f"    expert {sum(o.success for o in outcomes)}/{seeds} (openings {min(openings):.2f}-"
                f"{max(openings):.2f}), trips {_trips(outcomes)}\n"
                f"    expert, pull sized to the threshold: {sum(o.success for o in narrow)}/{seeds}, "
                f"trips {_trips(narrow)}\n"
                f"    perception at the ready pose {_perception(name, seeds, ready)}; "
                f"at the look pose {_perception(name, seeds, look)}",
                flush=True,
            )
    largest = max(folders, key=_faces)
    print(f"largest ({largest.relative_to(root)}, {_faces(largest)} faces): {_bare_pybullet(largest)}")
