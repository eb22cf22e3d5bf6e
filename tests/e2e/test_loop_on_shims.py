"""One full trial of the adaptation loop on the hardware robot against both shims (vcan0, loopback TCP).

The real wiring (`agent.adapters.build_adaptation_loop`: primitives executor, odometry reset, trial
store) over the real drivers. What a CI machine cannot supply is replaced, visibly: a scripted policy
(one OPEN primitive), a fixed grasp target in front of the arm (no door to perceive), a fixed reward.
Without visual odometry: the recorded T265 stream shows a robot at rest, which the reset would rightly
read as a disagreement with the wheels.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from agent.adapters import build_adaptation_loop
from agent.config import AgentConfig
from agent.hardware import HardwareConfig, VisualOdometrySelection, open_hardware_robot
from agent.loop import LoopConfig
from agent.rewards.button import ButtonConfig, ButtonRewardSource
from agent.trials import TrialStore
from agent.trials.record import SampledAction
from agent.types import PrimitiveType
from firmware_shims.xarm.process import MockProcess
from tests.e2e.shims import RangerEmulatorProcess, close_within
from tests.e2e.stand_ins import FixedGraspTarget, FixedReward, OperatorPresses
from tests.loop.fakes import ScriptedPolicy

# A hang must end in a traceback before the runner's own per-test limit (900 s). The limit is no
# speed bound: one trial takes about 20 s in a quiet guest, but with both host cores busy the two-trial
# close test ran past 240 s ("operator stop ... at trial 2 of 2", issue 24).
pytestmark = [pytest.mark.vcan, pytest.mark.e2e, pytest.mark.slow, pytest.mark.timeout(720)]

OPEN_FORWARD = SampledAction(
    types=(PrimitiveType.OPEN,),
    grasp_offset=(0.0, 0.0, 0.0),
    params=(0.3,),  # 0.3 x 0.25 m/s for 2 s: 0.15 m forward, then the reset drives back
    log_prob_types=0.0,
    log_prob_params=0.0,
    policy_version=0,
)


def test_one_full_trial_runs_on_the_shims_and_is_recorded(
    tmp_path: Path,
    ranger: RangerEmulatorProcess,
    xarm: MockProcess,
    hardware_config: HardwareConfig,
) -> None:
    config = dataclasses.replace(hardware_config, visual_odometry=VisualOdometrySelection(backend="none"))
    # The trial's hook moves 0.15 m without a success, so the object is asked whether it is closed:
    # asked, not read in the depth, as the shims' camera shows no door (the fixed reward says closed).
    agent_config = AgentConfig(
        adapt=LoopConfig(iterations=1, rollouts_per_iteration=1, seed=0, closed_check="ask")
    )
    robot = open_hardware_robot(config).open()
    try:
        with FixedReward() as reward:
            loop = build_adaptation_loop(
                robot,
                config=agent_config,
                object_id="shim-door",
                run_dir=tmp_path / "run",
                policy=ScriptedPolicy([OPEN_FORWARD]),  # type: ignore[arg-type]
                reward_source=reward,
                grasp_targets=FixedGraspTarget(),
            )
            summary = loop.run()
        wheel = robot.base.wheel_odometry()  # for the failure messages: what the driver read last
    finally:
        close_within(robot, "the hardware robot")
    assert summary.trials == 1
    assert summary.policy_version == 1
    record = TrialStore.open_existing(tmp_path / "run").load_trial(0)
    assert (record.reward, record.reward_source) == (0, "fixed-test-reward")
    assert not record.safety_events
    assert record.reset is not None
    assert record.reset.ok, record.reset
    truth = ranger.snapshot()
    # The reset brought the base back, as the emulator's own ground truth says (not the odometry):
    # within the trial gate's own error bounds (3 cm, 2 deg), the start being the emulator's origin.
    bounds = agent_config.odometry.trial_gate
    assert math.hypot(truth["x"], truth["y"]) <= bounds.max_position_error, (truth, wheel, record.reset)
    assert abs(truth["yaw"]) <= bounds.max_yaw_error, (truth, wheel, record.reset)
    assert not xarm.status()["moving"]


def _button_run(
    tmp_path: Path, hardware_config: HardwareConfig, keys: list[str], trials: int
) -> tuple[TrialStore, OperatorPresses]:
    """`trials` trials of OPEN_FORWARD on the shims, rewarded by the operator's presenter (`keys`, one per
    window: the reward, then "is it closed?" (after the close, and after a miss whose hook moved), then
    "close it by hand" when asked). Asked, not read in the depth: the shims' camera shows no door."""
    config = dataclasses.replace(hardware_config, visual_odometry=VisualOdometrySelection(backend="none"))
    agent_config = AgentConfig(
        adapt=LoopConfig(iterations=1, rollouts_per_iteration=trials, seed=0, closed_check="ask")
    )
    presses = OperatorPresses(keys)
    robot = open_hardware_robot(config).open()
    try:
        with ButtonRewardSource(ButtonConfig(window_s=5.0), reader=presses) as reward:
            loop = build_adaptation_loop(
                robot,
                config=agent_config,
                object_id="shim-door",
                run_dir=tmp_path / "run",
                policy=ScriptedPolicy([OPEN_FORWARD] * trials),  # type: ignore[arg-type]
                reward_source=reward,
                grasp_targets=FixedGraspTarget(),
            )
            loop.run()
    finally:
        close_within(robot, "the hardware robot")
    return TrialStore.open_existing(tmp_path / "run"), presses


def test_a_success_on_the_shims_runs_the_scripted_close_over_the_real_protocols(
    tmp_path: Path,
    ranger: RangerEmulatorProcess,
    xarm: MockProcess,
    hardware_config: HardwareConfig,
) -> None:
    # The operator presses "opened" for the reward, then "yes" when asked whether it is closed.
    store, presses = _button_run(tmp_path, hardware_config, ["KEY_PAGEDOWN", "KEY_PAGEDOWN"], trials=1)
    record = store.load_trial(0)
    assert (record.reward, record.reward_source) == (1, "button")
    assert record.close is not None
    assert (record.close.method, record.close.scripted_ok, record.close.operator_requests) == (
        "scripted",
        True,
        0,
    )
    assert not record.close.safety_events
    assert record.close_plan is not None
    # Between the reward's window and the "is it closed?" window the close re-grasped and released:
    # the xArm mock received moving commands over TCP then (its log, stamped on the same clock), and
    # everything ended stopped.
    reward_window, closed_window = presses.window_ns
    during = [c for c in xarm.control.call("command_log", since_ns=reward_window) if c[0] < closed_window]
    assert sum(nonzero for _, nonzero in during) >= 10, during
    assert dict(record.timings)["close"] > 0.0
    assert not xarm.status()["moving"]
    truth = ranger.snapshot()
    assert math.hypot(truth["x"], truth["y"]) <= 0.05, truth  # back where it started


def test_a_close_that_leaves_it_open_asks_the_operator_and_the_run_goes_on(
    tmp_path: Path,
    ranger: RangerEmulatorProcess,
    xarm: MockProcess,
    hardware_config: HardwareConfig,
) -> None:
    # Trial 0 opens (reward +1), the operator says it is still open after the close (failure), is asked
    # to close it by hand and presses; trial 1 runs and earns 0, its hook moved 0.15 m, so the operator
    # is asked whether it is closed, says yes, and nothing is closed.
    keys = ["KEY_PAGEDOWN", "KEY_PAGEUP", "KEY_PAGEDOWN", "KEY_PAGEUP", "KEY_PAGEDOWN"]
    store, presses = _button_run(tmp_path, hardware_config, keys, trials=2)
    first, second = store.load_trial(0), store.load_trial(1)
    assert first.reward == 1
    assert first.close is not None
    assert (first.close.method, first.close.scripted_ok, first.close.operator_requests) == (
        "operator",
        False,
        1,
    )
    assert not first.safety_events  # the operator's close is no safety trip
    assert (second.reward, second.close) == (0, None)
    assert any("asked whether the object reads closed" in n for n in second.notes)
    assert len(presses.window_ns) == 5
    assert not presses.keys
