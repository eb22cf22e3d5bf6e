"""Figures for `make demo`'s pieces on the real wiring: expert demo generation, a BC epoch, one adaptation
trial and one update on the pybullet robot, and the simulated-to-wall time ratio of a trial."""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from agent.trials import TrialStore
from harness.experiments.reproduce import ReproductionSettings, adapt_object, make_demos, train_bc
from harness.experiments.reproduce import _ObjectJob as ObjectJob


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="owmm-bench-demo-") as tmp:
        out = Path(tmp)
        base = ReproductionSettings(out_dir=out)
        agent = dataclasses.replace(
            base.agent, trainer=dataclasses.replace(base.agent.trainer, bc_max_epochs=10)
        )
        settings = dataclasses.replace(
            base,
            train_objects=("train-C1", "train-D1"),
            test_objects=("D1",),
            demos_per_object=3,
            iterations=1,
            rollouts=3,
            eval_trials=0,
            workers=1,
            agent=agent,
        )
        began = time.perf_counter()
        demos = make_demos(settings)
        demo_s = (time.perf_counter() - began) / 6
        began = time.perf_counter()
        bc = train_bc(settings, demos)
        epochs = sum(
            1 for line in (out / "bc" / "metrics.csv").read_text().splitlines()[1:] if ",bc," in line
        )
        bc_epoch_s = (time.perf_counter() - began) / max(1, epochs)
        began = time.perf_counter()
        adapt_object(ObjectJob(object_id="D1", index=0, settings=settings, demos_dir=demos, bc_checkpoint=bc))
        adapt_s = time.perf_counter() - began
        store = TrialStore.open_existing(out / "adapt" / "D1" / "run")
        sim_s = [s.duration_s for s in store.summaries()]
        updates = store.updates()
    print(f"expert demo (fresh world + trial, 2 objects x 3): {demo_s:.2f} s wall each")
    print(f"BC epoch on 6 demos (default network, 1 thread): {bc_epoch_s:.2f} s")
    print(f"adaptation, 3 trials + 1 update + setup on D1: {adapt_s:.1f} s wall in all")
    print(f"simulated time per trial: median {statistics.median(sim_s):.1f} s (max {max(sim_s):.1f} s)")
    print(f"simulated / wall time: {sum(sim_s) / adapt_s:.1f} x real time (setup and update included)")
    for update in updates:
        print(f"online update {update.iteration + 1}: {update.duration_s:.2f} s")
