"""The simulated world's speed: one trial's wall time and the simulated-time / wall-time factor."""

from __future__ import annotations

import time

import numpy as np

from agent.primitives import PrimitiveConfig
from harness.backend import open_sim_robot, world_of
from harness.catalogue import get_object
from harness.expert import expert_action, run_trial

OBJECTS = ("train-A1", "train-B1", "train-C1", "train-D1")


def main() -> None:
    cfg = PrimitiveConfig()
    print("object     build_s  trial_wall_s  trial_cpu_s  sim_s  sim/wall  success")
    walls, cpus, sims = [], [], []
    for object_id in OBJECTS:
        start = time.perf_counter()
        robot = open_sim_robot(object_id=object_id, seed=0)
        build = time.perf_counter() - start
        with robot:
            action = expert_action(get_object(object_id), cfg, np.random.default_rng(0))
            wall0, cpu0 = time.perf_counter(), time.process_time()
            outcome = run_trial(robot, action)
            wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        walls.append(wall)
        cpus.append(cpu)
        sims.append(outcome.sim_time_s)
        print(
            f"{object_id:10s} {build:7.2f}  {wall:12.2f}  {cpu:11.2f}  {outcome.sim_time_s:5.1f}"
            f"  {outcome.sim_time_s / wall:8.1f}  {outcome.success}"
        )
    print(
        f"mean trial: {np.mean(walls):.2f} s wall ({np.mean(cpus):.2f} s CPU)"
        f" for {np.mean(sims):.1f} s simulated: {np.sum(sims) / np.sum(walls):.1f}x real time"
        f" (CPU-time factor {np.sum(sims) / np.sum(cpus):.1f}x)"
    )
    with open_sim_robot(object_id="train-A1", seed=0) as robot:
        world = world_of(robot)
        robot.camera.read()
        start = time.perf_counter()
        for _ in range(10):
            robot.camera.read()
        print(f"render 128x128 RGB-D + labels: {(time.perf_counter() - start) / 10 * 1e3:.1f} ms per frame")
        start = time.perf_counter()
        steps = 600
        for _ in range(steps):
            world.step()
        per_step = (time.perf_counter() - start) / steps
        print(f"physics step ({world.config.physics_hz:.0f} Hz, arm servo included): {per_step * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
