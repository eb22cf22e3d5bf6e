"""The recorder and the loop's failed trials (issues 19 and 23 together): a trial the loop could not run
keeps its bag, and the bag says what perception refused from each view and why the trial failed; and
the fused odometry in a bag is the forecast a poll returns (odometry on integrate)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader

from agent.odometry.ekf import FusionConfig, OdometryFilter, PoseEstimate
from agent.odometry.fused_odometry import FusedOdometry
from agent.odometry.modes import MotionMode
from agent.recorder import messages as m
from agent.recorder.config import RecorderConfig
from agent.recorder.recorder import FlightRecorder
from agent.taps import Tap
from harness.odometry_sim import KinematicBase, SteppedClock
from tests.loop.fakes import Rig
from tests.loop.test_no_grasp_target import RefusingRequests

pytestmark = pytest.mark.unit


def _events(bag: Path) -> list[tuple[str, dict[str, object]]]:
    store = m.typestore()
    with Reader(bag) as reader:
        return [
            (msg.kind, json.loads(msg.json))
            for c, _, raw in reader.messages()
            if c.topic == "/owmm/events"
            for msg in [store.deserialize_cdr(raw, c.msgtype)]
        ]


def test_a_failed_trial_names_its_bag_and_the_bag_holds_every_refusal_and_the_failure(tmp_path: Path) -> None:
    rig = Rig(tmp_path / "run")
    cfg = rig.loop.config
    views, attempts = cfg.view_steps.views, cfg.grasp_target_attempts
    refused = (1 + views) * attempts
    rig.loop.steps.grasp_targets = RefusingRequests(set(range(2, 2 + refused)))  # every frame of trial 2
    with FlightRecorder(RecorderConfig(record="on")) as recorder:
        rig.robot.taps.add(recorder)  # the fakes' robot is open already: on the hub, not via attach_tap
        summary = rig.loop.run()
    assert summary.trials == 6
    assert recorder.stats.errors == 0
    assert rig.robot.taps.errors == 0
    failed = rig.store.load_trial(2)
    assert failed.failure is not None
    assert failed.bags == ("bags/run-trial-000002",)
    assert all(len(rig.store.load_trial(i).bags) == 1 for i in rig.store.trial_indices())

    events = _events(rig.store.run_dir / failed.bags[0])
    kinds = [kind for kind, _ in events]
    assert kinds[0] == "trial_started"
    assert kinds[-1] == "trial_ended"
    assert "action" not in kinds
    assert "grasp_target" not in kinds
    refusals = [body for kind, body in events if kind == "perception_refused"]
    assert [(r["view"], r["attempt"]) for r in refusals] == [
        (v, a) for v in range(views + 1) for a in range(1, attempts + 1)
    ]
    (why,) = [body for kind, body in events if kind == "trial_failed"]
    assert (why["kind"], why["reason"]) == (failed.failure.kind, failed.failure.reason)
    (reward,) = [body for kind, body in events if kind == "reward"]
    assert reward["value"] == 0

    ran = _events(rig.store.run_dir / rig.store.load_trial(3).bags[0])
    (target,) = [body for kind, body in ran if kind == "grasp_target"]
    assert target["view"] == 0
    assert [kind for kind, _ in ran if kind in ("action", "trial_failed")] == ["action"]


class _Estimates(Tap):
    def __init__(self) -> None:
        self.estimates: list[PoseEstimate] = []

    def fused_estimate(self, estimate: PoseEstimate) -> None:
        self.estimates.append(estimate)


def test_the_fused_tap_sees_the_forecast_each_poll_returns_not_the_filter_state() -> None:
    clock = SteppedClock(0.01)
    base = KinematicBase(clock, feedback_lag_s=0.25).open()  # every wheel frame read a quarter second late
    clock.sleep(0.5)
    tap = _Estimates()
    odometry = FusedOdometry(OdometryFilter(FusionConfig()), clock, base=base, vo=None, tap=tap)
    polled = []
    for _ in range(20):
        clock.sleep(0.02)
        polled.append(odometry.poll(MotionMode.STOPPED))
    odometry.measured()  # the state the forecasts start from: not a new estimate for the bag
    assert tap.estimates == polled
    assert tap.estimates[-1].stamp_ns == clock.now_ns()
    assert odometry.filter.stamp_ns < clock.now_ns()  # the forecast was not committed
    base.close()
