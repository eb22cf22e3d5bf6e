"""One adaptation run on the hardware robot against the shims, in its own process, that a test stops
with SIGTERM mid-trial: `python -m tests.e2e.stop_runner RUN_DIR XARM_IP`.

The pieces are test_loop_on_shims.py's (a scripted OPEN, a fixed grasp target, a fixed reward; no
visual odometry) under the CLI's own stop (`agent.service.stop.stop_on_signals`) and exit statuses.
It prints `OPEN` once the robot is open and `PHASE <name> <trials done>` as each phase begins (the
hook behind the service's STATUS= and WATCHDOG=1).

Nothing here imports torch (`agent.adapters` does, through the trainer): in a QEMU guest over 9p its
import alone outlasted the test's bound. So the loop is put together here as
`agent.adapters.build_adaptation_loop` does it, from the same pieces.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from pathlib import Path

from agent.config import AgentConfig
from agent.config.loader import from_mapping, load_toml
from agent.hardware import HardwareConfig, VisualOdometrySelection, open_hardware_robot
from agent.loop import AdaptationLoop, LoopConfig
from agent.odometry.ekf import OdometryFilter
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.resetter import OdometryResetter
from agent.odometry.return_to_start import ReturnToStart
from agent.primitives.executor import PrimitiveExecutor
from agent.rewards.interface import RewardSource
from agent.robot import Robot
from agent.service.exits import EXIT_DONE
from agent.service.stop import StopRequested, stop_on_signals
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from tests.e2e.stand_ins import FixedGraspTarget, FixedReward
from tests.loop.fakes import ScriptedPolicy

CONFIG_PATH = Path(__file__).resolve().parent / "hardware_shims.toml"
# 0.8 x 0.25 m/s for 2 s: the base is moving long enough for the test to see it and stop it there.
OPEN_FORWARD = SampledAction(
    types=(PrimitiveType.OPEN,),
    grasp_offset=(0.0, 0.0, 0.0),
    params=(0.8,),
    log_prob_types=0.0,
    log_prob_params=0.0,
    policy_version=0,
)


def _loop(robot: Robot, config: AgentConfig, run_dir: Path, reward: RewardSource) -> AdaptationLoop:
    """`agent.adapters.build_adaptation_loop` with `resetter_for_robot`, without visual odometry."""
    odometry = config.odometry
    fused = FusedOdometry(
        OdometryFilter(odometry.fusion, stamp_ns=robot.clock.now_ns()), robot.clock, base=robot.base, vo=None
    )
    resetter = OdometryResetter(
        ReturnToStart(robot.base, fused, robot.clock, odometry.reset), odometry.trial_gate
    )
    return AdaptationLoop(
        robot=robot,
        policy=ScriptedPolicy([OPEN_FORWARD]),
        executor=PrimitiveExecutor(config.primitives),
        resetter=resetter,
        grasp_targets=FixedGraspTarget(),
        reward_source=reward,
        run_dir=run_dir,
        object_id="shim-door",
        config=config.adapt,
        on_phase=lambda phase, done: print(f"PHASE {phase} {done}", flush=True),
    )


# The CLI's 5 s holds on the robot; the xArm SDK's disconnect alone takes seconds in a guest kernel.
GUEST_STOP_DEADLINE_S = 30.0


def main(argv: list[str]) -> int:
    run_dir, arm_ip = Path(argv[0]), argv[1]
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    data = load_toml(CONFIG_PATH)
    data["arm"]["ip"] = arm_ip
    hardware = from_mapping(HardwareConfig, data).resolved(CONFIG_PATH.parent)
    hardware = dataclasses.replace(hardware, visual_odometry=VisualOdometrySelection(backend="none"))
    # "Is it closed?" after a miss is asked (the fixed reward says closed): the shims' camera shows no door.
    config = AgentConfig(adapt=LoopConfig(iterations=1, rollouts_per_iteration=2, seed=0, closed_check="ask"))
    try:
        with (
            stop_on_signals(deadline_s=GUEST_STOP_DEADLINE_S),
            open_hardware_robot(hardware) as robot,
            FixedReward() as reward,
        ):
            print("OPEN", flush=True)
            _loop(robot, config, run_dir, reward).run()
    except StopRequested as stop:
        logging.getLogger("owmm").warning("stopped by %s: motion zeroed and devices closed", stop)
        return stop.exit_status
    return EXIT_DONE


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
