"""Real PartNet-Mobility objects in the harness: load time, sim/wall factor, the expert's success per
usable joint over a few seeds, and why a joint cannot be used.

Reads `OWMM_PARTNET_DIR` (a folder of `<Category>/<id>/` object folders), by default the shared
development set `../shared/assets/partnet-mobility` beside the project; skips with a message when
it is absent. `OWMM_PARTNET_SEEDS` sets the seeds per joint (default 3).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from agent.primitives import PrimitiveConfig
from harness.backend import open_sim_robot
from harness.catalogue import get_object
from harness.expert import expert_action, run_trial
from harness.partnet import PartNetError, PartNetOptions, load_partnet

DEFAULT_DIR = Path(__file__).resolve().parents[2] / "shared" / "assets" / "partnet-mobility"


def _links(folder: Path) -> list[str]:
    text = (folder / "semantics.txt").read_text() if (folder / "semantics.txt").is_file() else ""
    return [
        line.split()[0]
        for line in text.splitlines()
        if len(line.split()) >= 2 and line.split()[1] != "heavy" and line.split()[1] != "static"
    ]


def main() -> None:
    root = Path(os.environ.get("OWMM_PARTNET_DIR", str(DEFAULT_DIR)))
    seeds = int(os.environ.get("OWMM_PARTNET_SEEDS", "3"))
    folders = sorted(d.parent for d in root.glob("*/*/mobility.urdf")) if root.is_dir() else []
    if not folders:
        print(f"SKIPPED: no PartNet-Mobility objects under {root} (set OWMM_PARTNET_DIR)")
        return
    cfg = PrimitiveConfig()
    print("object:link                      cat  load_s  build_s  sim/wall  opened  trips  note")
    for folder in folders:
        for link in _links(folder):
            label = f"{folder.relative_to(root)}:{link}"
            start = time.perf_counter()
            try:
                load_partnet(folder, PartNetOptions(link=link))
            except PartNetError as err:
                print(f"{label:32s}  -    unusable: {str(err).split(': ', 1)[-1]}")
                continue
            load = time.perf_counter() - start
            name = f"partnet:{folder}:{link}"
            spec = get_object(name)
            wins = trips = 0
            sim_s = wall_s = build_s = 0.0
            openings = []
            for seed in range(seeds):
                t0 = time.perf_counter()
                robot = open_sim_robot(object_id=name, seed=seed)
                build_s += time.perf_counter() - t0
                with robot:
                    action = expert_action(spec, cfg, np.random.default_rng(seed))
                    t1 = time.perf_counter()
                    outcome = run_trial(robot, action)
                    wall_s += time.perf_counter() - t1
                sim_s += outcome.sim_time_s
                wins += outcome.success
                trips += outcome.safety_event is not None
                openings.append(outcome.opening)
            note = (
                f"handle at {spec.handle_height:.2f} m, standoff {spec.handle_standoff * 100:.1f} cm, "
                f"{spec.handle_length * 100:.0f} cm long; openings {min(openings):.2f}-{max(openings):.2f}"
            )
            print(
                f"{label:32s}  {spec.category}  {load:6.2f}  {build_s / seeds:7.2f}  {sim_s / wall_s:8.1f}"
                f"  {wins}/{seeds}    {trips}      {note}",
                flush=True,
            )
