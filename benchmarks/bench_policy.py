"""Policy figures: batch-1 inference latency on this CPU, one online update, parameters and memory."""

from __future__ import annotations

import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from agent.episodes import Episode
from agent.policy import OnlineTrial, PolicyConfig, PolicyTrainer, TrainerConfig
from agent.types import PrimitiveType

CAMERA_H, CAMERA_W = 480, 640  # a D435 colour frame, resized to the policy input inside sample()


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _camera_frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rgb = rng.integers(0, 256, (CAMERA_H, CAMERA_W, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 3.0, (CAMERA_H, CAMERA_W)).astype(np.float32)
    return rgb, depth


def _demo(rng: np.random.Generator, k: int) -> Episode:
    rgb, depth = _camera_frame(rng)
    return Episode(
        image_rgb=rgb,
        image_depth_m=depth,
        grasp_offset=(0.1, -0.2, 0.0),
        types=(PrimitiveType.UNLOCK, PrimitiveType.OPEN),
        params=(0.6, -0.8),
        object_id=f"bench-{k}",
        source="bench",
        stamp_ns=k,
    )


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def main() -> None:
    rss_before = _maxrss_mib()
    rng = np.random.default_rng(0)
    config = PolicyConfig()
    trainer_config = TrainerConfig(bc_max_epochs=1)
    demos = [_demo(rng, k) for k in range(10)]
    with tempfile.TemporaryDirectory() as folder:
        trainer = PolicyTrainer(config, trainer_config, Path(folder))
        trainer.train_bc(demos)  # one epoch: the figures below need a version-0 policy, not a good one
        print(
            f"policy: {config.image_size_px} px {'RGB-D' if config.use_depth else 'RGB'}, "
            f"N = {config.num_primitives}, device {config.device}, torch threads {torch.get_num_threads()}"
        )
        print(f"parameters: {trainer.policy.parameter_count():,}")
        checkpoint = trainer.store.path(0)
        print(f"checkpoint file: {checkpoint.stat().st_size / 1024:.0f} KiB")

        rgb, depth = _camera_frame(rng)
        for _ in range(20):
            trainer.policy.sample(rgb, depth)
        latencies_ms = []
        for _ in range(300):
            start = time.perf_counter()
            trainer.policy.sample(rgb, depth)
            latencies_ms.append((time.perf_counter() - start) * 1e3)
        print(
            f"sample() at batch 1 from a {CAMERA_W} x {CAMERA_H} RGB-D frame (resize included): "
            f"p50 {_percentile(latencies_ms, 50):.2f} ms, p99 {_percentile(latencies_ms, 99):.2f} ms "
            f"(aim: p99 < 10 ms)"
        )

        small = torch.rand(1, config.in_channels, config.image_size_px, config.image_size_px)
        net = trainer.policy.network
        with torch.no_grad():
            forward_ms = []
            for i in range(320):
                start = time.perf_counter()
                features = net.features(small)
                net.action_distribution(features, net.type_logits(features).argmax(-1))
                if i >= 20:
                    forward_ms.append((time.perf_counter() - start) * 1e3)
        print(
            f"network forward only: p50 {_percentile(forward_ms, 50):.2f} ms, "
            f"p99 {_percentile(forward_ms, 99):.2f} ms"
        )

        update_s: list[float] = []
        update_no_save_s: list[float] = []
        for repeat in range(6):
            trials = []
            for i in range(5):
                frame_rgb, frame_depth = _camera_frame(rng)
                s = trainer.policy.sample(frame_rgb, frame_depth)
                trials.append(
                    OnlineTrial(
                        image_rgb=frame_rgb,
                        image_depth_m=frame_depth,
                        types=s.types,
                        grasp_offset=s.grasp_offset,
                        params=s.params,
                        reward=float(i % 2),
                    )
                )
            start = time.perf_counter()
            trainer.online_update(trials, demos, save=repeat % 2 == 1)
            (update_s if repeat % 2 == 1 else update_no_save_s).append(time.perf_counter() - start)
        print(
            f"online_update (5 online + 5 offline, {trainer_config.online_gradient_steps} gradient steps): "
            f"median {statistics.median(update_s):.3f} s with its checkpoint write, "
            f"{statistics.median(update_no_save_s):.3f} s without (aim: < 1 s)"
        )
    print(f"peak RSS growth while building, sampling and updating: {_maxrss_mib() - rss_before:.0f} MiB")
    print(f"peak RSS of this process: {_maxrss_mib():.0f} MiB")
    load1, load5, _ = os.getloadavg()
    print(f"machine load while measuring: {load1:.1f} (1 min), {load5:.1f} (5 min) on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
