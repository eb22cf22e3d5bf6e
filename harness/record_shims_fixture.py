"""Re-record the replay tier's fixtures of the whole agent against the firmware shims (docs/recorder.md):

    python -m harness.record_shims_fixture harness/fixtures/recorded

Each is one trial of `owmm adapt`, the real CLI in a process of its own, on the hardware backend: the Ranger
driver talks the Ranger's CAN frames to the emulator, the xArm driver the SDK's TCP protocol to the
mock, the camera replays harness/fixtures/door_d435, perception finds the handle in those frames, a
tiny BC policy samples the action, the safety monitor watches the mock's currents and the operator's
answer comes on the terminal. The flight recorder is on. The CAN bus is python-can's `udp_multicast`
by default, where this kernel has no CAN; `--can-interface socketcan --can-channel vcan0` records on a
kernel vcan0 (run it beside one: `tests/vcan/run.py --exec python -m harness.record_shims_fixture OUT
--can-interface socketcan --can-channel vcan0`). Which one recorded a fixture is in its `recorded.json`.

Needs root (the mock listens on port 502) and, for udp_multicast, msgpack. Unlike the simulated
fixtures (harness.record_fixtures) it runs in wall time against real processes, so a re-recording
makes the same decisions of perception, policy and safety (`owmm replay` checks these), while the bag's
timing and the shims' currents differ from run to run.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from agent.arm.thresholds import load_thresholds
from agent.config import load_config
from agent.episodes import save_episode
from agent.policy.trainer import PolicyTrainer
from agent.trials import TrialStore
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from firmware_shims.rig import ShimRig, hardware_toml, running_shims, why_shims_cannot_run
from harness.fixtures.door_bag import camera_calibration_toml
from harness.record_fixtures import TINY_POLICY_TOML, tiny_demos

REPO = Path(__file__).resolve().parents[1]
TEMPLATE = REPO / "tests" / "e2e" / "hardware_shims.toml"
OPERATOR_ANSWERS = "0\n" * 4  # the trial's reward, and any question after it: "failed"
E2E_THRESHOLDS = TEMPLATE.parent / "current_thresholds.toml"  # the template's own limits


@dataclass(frozen=True, kw_only=True)
class ShimScenario:
    """One fixture against the shims: its name, what makes it, and the arm's trip limits that differ
    from the e2e tier's (`lowered_a`: (joint index from 0, |I| limit in A))."""

    name: str
    what: str
    lowered_a: tuple[tuple[int, float], ...] = ()

    def thresholds_a(self) -> tuple[float, ...]:
        limits = list(load_thresholds(E2E_THRESHOLDS).thresholds_a)
        for joint, limit in self.lowered_a:
            limits[joint] = limit
        return tuple(limits)


# One scenario: the fixtures share issue 23's 20 MiB with the others, and this one holds a whole trial
# (perception, the policy's sample, the trip, the reward) and the close after it (two more trips and
# the operator's confirmation). A plain trial answered 0 (3 MB) was dropped to stay under the budget.
SCENARIOS = (
    ShimScenario(
        name="shims_safety_trip",
        what="joint 2's limit at 0.5 A, under the load the mock's current model puts on it in the pull: "
        "the monitor trips, and the driver stops the arm and the base",
        lowered_a=((1, 0.5),),
    ),
)

# The agent's settings: the hardware backend, perception by the depth-plane segmenter on the replayed
# door (camera.toml beside this file), the tiny policy of the simulated fixtures, the recorder on and
# the operator on the terminal. One try of the return to start, long enough to drive back the metre
# and more the grasp's approach drove (at the shims config's 0.3 m/s). Paths are relative to the
# repository root, where the replay tier runs.
CONFIG = (
    """\
# Written by `python -m harness.record_shims_fixture`; the config this fixture was recorded with.
[robot]
backend = "hardware"

[reward]
kind = "terminal"

[adapt]
iterations = 1
rollouts_per_iteration = 1
seed = 3
reset_attempts = 1

[odometry.reset]
time_limit_s = 30.0

[recorder]
record = "on"

[grasp]
source = "perception"
calibration_path = "{calibration}"

[perception.segmentation]
backend = "depth_plane"
fallback = false

"""
    + TINY_POLICY_TOML
)


# A short pull, as a policy draw is recorded (log-probabilities do not matter to BC).
PULL = SampledAction(
    types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
    grasp_offset=(0.0, 0.0, 0.0),
    params=(-0.4, -0.4),
    log_prob_types=0.0,
    log_prob_params=0.0,
    policy_version=0,
)


def _thresholds_toml(scenario: ShimScenario) -> str:
    values = ", ".join(f"{a:.3f}" for a in scenario.thresholds_a())
    return (
        'schema_version = 1\narm = "xarm6"\n'
        f"thresholds_a = [{values}]\nmargin = 1.5\n"
        f'source = "harness.record_shims_fixture {scenario.name}: {scenario.what}"\nrecorded = ""\n'
    )


def record(scenario: ShimScenario, out: Path, rig: ShimRig, *, timeout_s: float) -> Path:
    """Record `scenario` into `out/<name>` (replacing it); returns that folder."""
    folder = out / scenario.name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    calibration = (folder / "camera.toml").resolve()
    if calibration.is_relative_to(REPO):  # a committed fixture names it from the repository root
        calibration = calibration.relative_to(REPO)
    (folder / "config.toml").write_text(CONFIG.format(calibration=calibration))
    (folder / "camera.toml").write_text(camera_calibration_toml())
    config = load_config(folder / "config.toml")
    with tempfile.TemporaryDirectory(prefix="owmm-shims-fixture-") as scratch_name:
        scratch = Path(scratch_name)
        demos = tiny_demos(PULL, object_id="shim-door", source="record_shims_fixture", seed=3)
        for k, demo in enumerate(demos):
            save_episode(scratch / "demos" / f"demo-{k}", demo)
        PolicyTrainer(config.policy, config.trainer, scratch / "bc").train_bc(demos)
        hardware = scratch / "hardware.toml"
        text = hardware_toml(TEMPLATE, rig, paths=("../../harness/",), visual_odometry=False)
        (scratch / "current_thresholds.toml").write_text(_thresholds_toml(scenario))
        hardware.write_text(text)  # its "current_thresholds.toml" is the scenario's, beside it
        argv = [sys.executable, "-m", "agent", "--config", str(folder / "config.toml"), "adapt",
                "--object", "shim-door", "--checkpoint", str(scratch / "bc/checkpoints/policy-v00000.pt"),
                "--demos", str(scratch / "demos"), "--run-dir", str(folder / "run"),
                "--hardware-config", str(hardware)]  # fmt: skip
        with running_shims(rig, cwd=REPO):
            done = subprocess.run(
                argv,
                cwd=REPO,
                input=OPERATOR_ANSWERS,
                capture_output=True,
                text=True,
                timeout=timeout_s,
                check=False,
            )
    if done.returncode != 0:
        raise RuntimeError(f"owmm adapt exited {done.returncode}:\n{done.stderr[-3000:]}")
    (folder / "run" / "owmm.lock").unlink(missing_ok=True)  # the run lock's file: only a live run holds it
    (folder / "recorded.json").write_text(
        json.dumps(
            {
                "command": "python -m harness.record_shims_fixture " + " ".join(sys.argv[1:]),
                "can_interface": rig.can_interface,
                "can_channel": rig.can_channel,
                "xarm_ip": rig.xarm_ip,
                "kernel": platform.release(),
            },
            indent=2,
        )
        + "\n"
    )
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m harness.record_shims_fixture", description=__doc__.splitlines()[0]
    )
    parser.add_argument("out", type=Path, help="the fixtures folder (harness/fixtures/recorded)")
    parser.add_argument("--can-interface", default="udp_multicast", choices=("udp_multicast", "socketcan"))
    parser.add_argument("--can-channel", default=None, help="default: the rig's multicast group, or vcan0")
    parser.add_argument("--timeout-s", type=float, default=900.0, help="each trial's hang guard")
    parser.add_argument(
        "--only", action="append", choices=[s.name for s in SCENARIOS], help="these scenarios"
    )
    args = parser.parse_args(argv)
    channel = args.can_channel or ("vcan0" if args.can_interface == "socketcan" else ShimRig().can_channel)
    rig = ShimRig(can_interface=args.can_interface, can_channel=channel)
    why_not = why_shims_cannot_run(rig)
    if why_not is not None:
        print(f"cannot record against the shims here: {why_not}", file=sys.stderr)
        return 2
    for scenario in SCENARIOS:
        if args.only and scenario.name not in args.only:
            continue
        folder = record(scenario, args.out, rig, timeout_s=args.timeout_s)
        trial = TrialStore.open_existing(folder / "run").load_trial(0)
        size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
        print(
            f"{scenario.name}: reward {trial.reward} from {trial.reward_source}, "
            f"{len(trial.safety_events)} trips, failure {trial.failure}, "
            f"reset {'ok' if trial.reset and trial.reset.ok else trial.reset}, {size} B"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
