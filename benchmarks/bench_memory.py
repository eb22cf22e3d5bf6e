"""Peak resident memory (VmHWM) of the agent's processes, each measured in a fresh interpreter of its own.

First what each heavy library costs imported alone (python and numpy included), then the agent's
processes: a bare `import agent`; the imports of the robot's process (`owmm adapt` on the hardware
backend, up to opening the robot); a policy build, sample and update (what bench_policy does);
`owmm adapt` on the simulated robot for one trial and one update; and that run on the hardware
backend against the firmware shims, when this machine can host them (see `_hardware_unavailable`).

Each runs as `python -m benchmarks.bench_memory --case NAME DIR` and reports its own VmHWM from /proc:
a child's `ru_maxrss` would also count the parent's pages at the fork, and a process that has run
other benchmarks (`make bench` runs them all in one) reports their imports as its own.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
AIM_MB = 400  # the robot process's aim on the Jetson, whose CPU and GPU share this memory
HEAVY = (
    "torch",
    "torch._dynamo",
    "sympy",
    "cv2",
    "scipy",
    "scipy.stats",
    "filterpy",
    "pybullet",
    "matplotlib",
    "transformers",
    "rosbags",
    "harness",
    "calibration",
)
# The agent's TOML for the hardware case: the replay camera's door seen by the depth-plane segmenter,
# the operator's answer on stdin. The return to start is cut short: on the shims over udp_multicast
# the reset after the approach does not converge (it drives the base away sideways), and one try of
# 5 s is enough for the memory figure.
HARDWARE_AGENT_TOML = """
[robot]
backend = "hardware"
[reward]
kind = "terminal"
[grasp]
source = "perception"
calibration_path = "{folder}/camera.toml"
[perception.segmentation]
backend = "depth_plane"
fallback = false
[adapt]
reset_attempts = 1
[odometry.reset]
time_limit_s = 5.0
"""
# Imported alone, each in a fresh interpreter. "torch.optim first use" is torch with one Adam step, which
# imports torch._dynamo and sympy (agent/policy/optimizers.py avoids it).
LIBRARIES = (
    "numpy",
    "torch",
    "torch.optim first use",
    "cv2",
    "scipy.special",
    "scipy.stats",
    "filterpy.kalman",
    "can",
    "xarm.wrapper",
    "rosbags.highlevel",
    "pybullet",
    "matplotlib.pyplot",
    "transformers",
)


# ---- what each child process runs ----------------------------------------------------------------------


def _peak_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmHWM in /proc/self/status")


def _case_import_agent(folder: Path) -> None:
    import agent  # noqa: F401


def _import_library(name: str) -> None:
    if name == "torch.optim first use":
        import torch

        p = torch.nn.Parameter(torch.ones(1))
        p.grad = torch.ones(1)
        torch.optim.Adam([p]).step()
    else:
        with contextlib.redirect_stdout(io.StringIO()):  # pybullet and the xArm SDK print on import
            importlib.import_module(name)


def _case_robot_imports(folder: Path) -> None:
    # What `owmm adapt --hardware-config ...` imports before it opens the robot (agent/cli/learn_cmd.py).
    from agent.cli import build_parser
    from agent.robot import load_robot_factory

    build_parser(["adapt", "--object", "door"])
    import agent.adapters
    import agent.hardware
    import agent.policy.checkpoints  # noqa: F401

    load_robot_factory("hardware")


def _case_policy(folder: Path) -> None:
    from benchmarks import bench_policy

    with contextlib.redirect_stdout(io.StringIO()):
        bench_policy.main()


def _case_prepare(folder: Path) -> None:
    """Synthetic demos at the simulated D435's 128 px and a one-epoch BC checkpoint of the default policy
    (`owmm adapt` needs one; how good it is does not matter here)."""
    import numpy as np

    from agent.episodes import Episode, save_episode
    from agent.policy import PolicyConfig, PolicyTrainer, TrainerConfig
    from agent.types import PrimitiveType

    rng = np.random.default_rng(0)
    demos = []
    for k in range(4):
        demo = Episode(
            image_rgb=rng.integers(0, 256, (128, 128, 3), dtype=np.uint8),
            image_depth_m=rng.uniform(0.5, 2.0, (128, 128)).astype(np.float32),
            grasp_offset=(0.0, 0.0, 0.0),
            types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
            params=(-0.6, -0.6),
            object_id="synthetic",
            source="bench_memory",
            stamp_ns=k,
            success=True,
        )
        save_episode(folder / "demos" / f"demo-{k}", demo)
        demos.append(demo)
    PolicyTrainer(PolicyConfig(), TrainerConfig(bc_max_epochs=1), folder / "bc").train_bc(demos)


def _adapt_argv(folder: Path, run: str) -> list[str]:
    return ["adapt", "--object", "D1", "--iterations", "1", "--rollouts", "1", "--seed", "0",
            "--checkpoint", str(folder / "bc" / "checkpoints" / "policy-v00000.pt"),
            "--demos", str(folder / "demos"), "--run-dir", str(folder / run)]  # fmt: skip


def _case_adapt_sim(folder: Path) -> None:
    from agent.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        status = main([*_adapt_argv(folder, "run-sim"), "--reward", "sim"])
    if status != 0:
        raise RuntimeError(f"owmm adapt on the simulated robot: exit status {status}")


def _case_adapt_hardware(folder: Path) -> None:
    from agent.cli import main

    argv = ["--config", str(folder / "agent.toml"), *_adapt_argv(folder, "run-hardware"),
            "--hardware-config", str(folder / "hardware.toml")]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        status = main(argv)
    if status != 0:
        raise RuntimeError(f"owmm adapt on the hardware backend: exit status {status}")


CASES: dict[str, Callable[[Path], None]] = {
    "import-agent": _case_import_agent,
    "robot-imports": _case_robot_imports,
    "policy": _case_policy,
    "prepare": _case_prepare,
    "adapt-sim": _case_adapt_sim,
    "adapt-hardware": _case_adapt_hardware,
}


def _child(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_memory")
    parser.add_argument("--case", choices=sorted(CASES))
    parser.add_argument("--library", choices=LIBRARIES)
    parser.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    if args.library is not None:
        _import_library(args.library)
    else:
        CASES[args.case](args.folder)
    loaded = [m for m in HEAVY if m in sys.modules]
    print(json.dumps({"peak_mib": _peak_mib(), "modules": loaded}))
    return 0


# ---- the parent: one child per case --------------------------------------------------------------------


def _run(
    case: str, folder: Path, *, stdin: str = "", timeout_s: float = 600.0, option: str = "--case"
) -> dict[str, Any]:
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_memory", option, case, str(folder)],
        cwd=REPO,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"case {case}: exit status {done.returncode}: {done.stderr.strip()[-2000:]}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    result["wall_s"] = time.perf_counter() - start
    return result


def _print(label: str, result: dict[str, Any]) -> None:
    peak = float(result["peak_mib"])
    modules = ", ".join(result["modules"]) or "none of them"
    print(f"{label:52s} {peak:5.0f} MiB ({peak * 1.048576:4.0f} MB) {result['wall_s']:6.1f} s")
    print(f"    heavy modules loaded: {modules}")


# The shims run on `firmware_shims.rig.ShimRig()`'s defaults (udp_multicast, a loopback xArm). The rig is
# imported in the parent's functions only, so that no measured child imports it.


def hardware_unavailable() -> str | None:
    """Why this machine cannot host the shims, or None."""
    from firmware_shims.rig import ShimRig, why_shims_cannot_run

    return why_shims_cannot_run(ShimRig())


@contextlib.contextmanager
def _shims(folder: Path) -> Iterator[None]:
    """Both firmware shims on udp_multicast, and the hardware TOML (tests/e2e's) pointing at them."""
    from firmware_shims.rig import ShimRig, hardware_toml, running_shims
    from harness.fixtures.door_bag import camera_calibration_toml

    rig = ShimRig()
    with running_shims(rig, cwd=REPO):
        (folder / "hardware.toml").write_text(
            hardware_toml(
                REPO / "tests" / "e2e" / "hardware_shims.toml",
                rig,
                paths=("current_thresholds.toml", "../../harness/"),
                visual_odometry=False,  # test_loop_on_shims.py: the recorded T265 stream is at rest
            )
        )
        (folder / "camera.toml").write_text(camera_calibration_toml())
        (folder / "agent.toml").write_text(HARDWARE_AGENT_TOML.format(folder=folder))
        yield


def main() -> None:
    folder = Path(tempfile.mkdtemp(prefix="owmm-bench-memory-"))
    try:
        print("peak resident memory (VmHWM), one fresh process each")
        print("a library imported alone (python itself included):")
        for name in LIBRARIES:
            try:
                result = _run(name, folder, option="--library")
            except RuntimeError as err:  # an extra that is not installed here
                print(f"    {name:24s} not importable: {str(err).splitlines()[-1][:80]}")
                continue
            print(f"    {name:24s} {result['peak_mib']:5.0f} MiB {result['wall_s']:5.1f} s")
        print(f"the agent's processes (aim for the robot's: < {AIM_MB} MB):")
        _print("import agent", _run("import-agent", folder))
        _print("the robot process's imports (owmm adapt, hardware)", _run("robot-imports", folder))
        _print("policy build + sample + update (bench_policy)", _run("policy", folder))
        _run("prepare", folder)
        _print("owmm adapt, simulated robot, 1 x 1", _run("adapt-sim", folder))
        why_not = hardware_unavailable()
        if why_not is not None:
            print(f"owmm adapt, hardware backend on the shims: skipped ({why_not})")
        else:
            with _shims(folder):
                result = _run("adapt-hardware", folder, stdin="0\n" * 3)
            _print("owmm adapt, hardware backend on the shims, 1 x 1", result)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(_child(sys.argv[1:]))
