"""A trial recorded on the simulated robot: the bag opens in the independent `mcap` reader and in
rosbags', and holds what the devices and the loop handed out (compared with a second tap)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from agent.adapters import attach_flight_recorder, build_adaptation_loop
from agent.config import AgentConfig
from agent.loop import LoopConfig, PrivilegedGraspTargets
from agent.primitives import PrimitiveConfig
from agent.recorder import messages as m
from agent.recorder.config import RecorderConfig
from agent.recorder.recorder import FlightRecorder
from agent.recorder.replay_run import replay_bag
from agent.rewards.oracle import SimOracleRewardSource
from agent.trials import TrialRecord, TrialStore
from harness.catalogue import get_object
from harness.experiments.simrobot import open_practice_robot
from harness.expert import expert_action
from tests.loop.fakes import ScriptedPolicy
from tests.recorder.witness import Witness

pytestmark = pytest.mark.sim


@dataclass
class Recorded:
    run_dir: Path
    record: TrialRecord
    bag: Path
    witness: Witness
    recorder: FlightRecorder


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """One trial on A1 turned the wrong way: it trips on current, so every stream has something."""
    run_dir = tmp_path_factory.mktemp("rec") / "run"
    spec = get_object("A1")
    right = expert_action(spec, PrimitiveConfig(), np.random.default_rng(0))
    wrong = dataclasses.replace(right, params=(-right.params[0], right.params[1]))
    config = AgentConfig(
        adapt=LoopConfig(iterations=1, rollouts_per_iteration=1, seed=3),
        recorder=RecorderConfig(record="on", chunk_bytes=64 * 1024),
    )
    robot = open_practice_robot("A1", seed=3)
    witness = Witness()
    recorder = attach_flight_recorder(robot, config)
    assert recorder is not None
    robot.attach_tap(witness)
    with recorder, robot, SimOracleRewardSource(robot.sim) as reward:  # type: ignore[arg-type]
        build_adaptation_loop(
            robot,
            config=config,
            object_id="A1",
            run_dir=run_dir,
            policy=ScriptedPolicy([wrong]),  # type: ignore[arg-type]
            reward_source=reward,
            grasp_targets=PrivilegedGraspTargets(),
        ).run()
    record = TrialStore.open_existing(run_dir).load_trial(0)
    assert len(record.bags) == 1
    # Every stream the comparisons below count must have had something in it.
    assert witness.frames
    assert witness.currents
    assert witness.base_commands
    assert witness.arm_commands
    assert witness.wheel_stamps
    assert witness.events
    return Recorded(run_dir, record, run_dir / record.bags[0], witness, recorder)


def _mcap_file(bag: Path) -> Path:
    (path,) = bag.glob("*.mcap")
    return path


def _messages(bag: Path) -> list[tuple[str, Any, int]]:
    """(topic, message, log time) of every message, read with rosbags and deserialised."""
    store = m.typestore()
    with Reader(bag) as reader:
        return [(c.topic, store.deserialize_cdr(raw, c.msgtype), t) for c, t, raw in reader.messages()]


def test_the_trial_record_names_its_bag_inside_the_run_folder(recorded: Recorded) -> None:
    assert recorded.record.bags == ("bags/run-trial-000000",)
    assert (recorded.bag / "metadata.yaml").is_file()
    assert recorded.recorder.stats.errors == 0
    assert recorded.recorder.stats.dropped == 0


def test_the_independent_mcap_reader_sees_every_stream_with_standard_schemas(recorded: Recorded) -> None:
    with _mcap_file(recorded.bag).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        counts = Counter(ch.topic for _, ch, _ in reader.iter_messages())
    assert topics == {
        "/camera/color/image_raw": "sensor_msgs/msg/Image",
        "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
        "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
        "/t265/odom": "nav_msgs/msg/Odometry",
        "/t265/confidence": "std_msgs/msg/UInt8",
        "/odom/wheel": "nav_msgs/msg/Odometry",
        "/odom/fused": "nav_msgs/msg/Odometry",
        "/arm/joint_states": "sensor_msgs/msg/JointState",
        "/arm/command": "owmm_msgs/msg/ArmCommand",
        "/base/cmd_vel": "geometry_msgs/msg/TwistStamped",
        "/owmm/events": "owmm_msgs/msg/Event",
    }
    w = recorded.witness
    assert counts["/camera/color/image_raw"] == len(w.frames)
    assert counts["/arm/joint_states"] == len(w.currents)
    assert counts["/base/cmd_vel"] == len(w.base_commands)
    assert counts["/arm/command"] == len(w.arm_commands)
    assert counts["/odom/wheel"] == len(w.wheel_stamps)
    assert summary.statistics is not None
    assert summary.statistics.message_count == sum(counts.values())


def test_images_deserialise_to_the_frames_the_agent_read(recorded: Recorded) -> None:
    got = {
        m.stamp_ns_of(msg.header): msg
        for topic, msg, _ in _messages(recorded.bag)
        if topic == "/camera/aligned_depth_to_color/image_raw"
    }
    colour = {
        m.stamp_ns_of(msg.header): msg
        for topic, msg, _ in _messages(recorded.bag)
        if topic == "/camera/color/image_raw"
    }
    frames = recorded.witness.frames.values()
    assert sorted(got) == sorted(f.stamp_ns for f in frames)
    for frame in frames:
        np.testing.assert_array_equal(m.image_array(colour[frame.stamp_ns]), frame.rgb)
        np.testing.assert_array_equal(m.image_array(got[frame.stamp_ns]), frame.depth_m)


def test_joint_currents_and_commands_deserialise_to_what_was_sent(recorded: Recorded) -> None:
    messages = _messages(recorded.bag)
    joints = [
        (m.stamp_ns_of(msg.header), tuple(msg.effort))
        for topic, msg, _ in messages
        if topic == "/arm/joint_states"
    ]
    assert joints == [(c.stamp_ns, c.amps) for c in recorded.witness.currents]
    base = [
        (m.stamp_ns_of(msg.header), (msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z))
        for topic, msg, _ in messages
        if topic == "/base/cmd_vel"
    ]
    assert base == [(t, tuple(tw)) for t, tw in recorded.witness.base_commands]
    kinds = [msg.kind for topic, msg, _ in messages if topic == "/arm/command"]
    assert kinds == [k for _, k, _ in recorded.witness.arm_commands]


def test_the_trip_and_the_decisions_are_events_matching_the_trial_record(recorded: Recorded) -> None:

    events = [
        (msg.kind, json.loads(msg.json), t)
        for topic, msg, t in _messages(recorded.bag)
        if topic == "/owmm/events"
    ]
    by_kind = {kind: body for kind, body, _ in events}
    r = recorded.record
    assert r.safety_events
    trip = r.safety_events[0]
    assert by_kind["safety_trip"]["threshold_a"] == trip.threshold_a
    assert by_kind["safety_trip"]["value_a"] == trip.value_a
    assert [t for kind, _, t in events if kind == "safety_trip"] == [trip.stamp_ns]
    assert by_kind["grasp_target"]["p_base"] == list(r.grasp_target.p_base)
    assert by_kind["action"]["params"] == list(r.action.params)
    assert by_kind["reward"] == {"value": -1, "source": "safety", "reason": r.reward_reason}
    assert next(k for k, _, _ in events) == "trial_started"
    # The sample that tripped is in the bag (taps see a sample before the monitor does).
    over = [
        msg
        for topic, msg, _ in _messages(recorded.bag)
        if topic == "/arm/joint_states" and m.stamp_ns_of(msg.header) == trip.stamp_ns
    ]
    assert over
    assert abs(over[0].effort[trip.joint]) == pytest.approx(abs(trip.value_a))


def test_trials_show_names_the_bag_and_its_topics(
    recorded: Recorded, capsys: pytest.CaptureFixture[str]
) -> None:
    from agent.cli.trials_cmd import run_show

    assert run_show(argparse.Namespace(run_dir=recorded.run_dir, index=0)) == 0
    out = capsys.readouterr().out
    assert f"bag             {recorded.bag}" in out
    joints = next(line for line in out.splitlines() if "/arm/joint_states" in line)
    assert joints.split() == [
        "/arm/joint_states",
        str(len(recorded.witness.currents)),
        "sensor_msgs/msg/JointState",
    ]
    assert "/camera/color/image_raw" in out


def test_a_replay_of_the_sim_trial_trips_where_the_robot_s_monitor_tripped(recorded: Recorded) -> None:
    """The thresholds reach the bag through `Robot.attach_tap`; the simulator's own decisions
    (privileged targets, the oracle reward) and a scripted policy are reported, not guessed."""
    report = replay_bag(recorded.bag, AgentConfig())
    verdicts = {d.name: d.verdict for d in report.decisions}
    assert verdicts["safety: first current trip"] == "same"
    assert verdicts["safety: current trips"] == "same"
    assert verdicts["reward"] == "same"  # -1 from safety, on the replayed trip
    assert verdicts["policy: sample"] == "not replayable"  # a scripted policy has no checkpoint
    assert not report.differs
