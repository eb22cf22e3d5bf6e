"""`owmm replay` on a trial the test records itself with the recorder: the run's own decision makers
(depth-plane perception on a harness frame, a tiny policy's checkpoint, the safety monitor) make the
same decisions again; a changed input makes one differ and the command exit 1. No clock, no sleeps."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import cast

import numpy as np
import pytest

from agent.adapters import PerceptionGraspTargets
from agent.camera.interface import RGBDFrame
from agent.cli import main
from agent.config import load_config
from agent.episodes import Episode
from agent.loop.config import policy_rng
from agent.perception.calibration_files import load_camera_calibration
from agent.perception.service import build_segmenter
from agent.policy.loop_adapter import LoopPolicy
from agent.policy.trainer import PolicyTrainer
from agent.recorder import replay as r
from agent.recorder.config import RecorderConfig
from agent.recorder.read import Event, RecordedTrial, read_trial
from agent.recorder.recorder import FlightRecorder
from agent.robot import Robot
from agent.safety import JointCurrents, SafetyMonitor
from agent.trials import TrialStore
from agent.types import PrimitiveType
from tests.perception.test_depth_plane_low_resolution import _frame
from tests.trials.factory import MANIFEST, make_record

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
THRESHOLDS_A = (6.0, 6.0, 5.0, 6.0, 6.0, 6.0)
TINY_POLICY = """
[policy]
image_size_px = 16
use_depth = false
encoder_channels = [8, 16]
encoder_pool_cells = 2
feature_dim = 16
hidden_dim = 16

[trainer]
bc_max_epochs = 1
"""


def _config_file(tmp_path: Path) -> Path:
    """harness/experiments/perception.toml (depth-plane perception, the sim camera) and a tiny policy."""
    text = (ROOT / "harness/experiments/perception.toml").read_text()
    text = text.replace('"calibration/sim/camera.toml"', f'"{ROOT / "calibration/sim/camera.toml"}"')
    path = tmp_path / "run.toml"
    path.write_text(text + TINY_POLICY)
    return path


def _currents(peak_a: float) -> list[JointCurrents]:
    """Joint 2 (index 2) rises to `peak_a` for reports 30..34, then falls back."""
    return [
        JointCurrents(1_000 + 10 * k, (1.0, 1.0, peak_a if 30 <= k < 35 else 2.0, 1.0, 1.0, 1.0))
        for k in range(60)
    ]


def _demos(rng: np.random.Generator) -> list[Episode]:
    return [
        Episode(
            image_rgb=rng.integers(0, 255, (16, 16, 3), dtype=np.uint8),
            image_depth_m=None,
            grasp_offset=(0.0, 0.0, 0.0),
            types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
            params=(-0.6, -0.6),
            object_id="synthetic",
            source="test",
            stamp_ns=time.time_ns(),
            success=True,
        )
        for _ in range(4)
    ]


@dataclasses.dataclass
class Recorded:
    config: Path
    run_dir: Path
    bag: Path
    final_stamp_ns: int


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """One trial as the loop runs it, with the run's real decision makers, recorded into a bag."""
    tmp = tmp_path_factory.mktemp("replay")
    config_path = _config_file(tmp)
    config = load_config(config_path)
    run_dir = tmp / "run"
    store = TrialStore.create(run_dir, MANIFEST)
    trainer = PolicyTrainer(config.policy, config.trainer, run_dir)
    trainer.train_bc(_demos(np.random.default_rng(0)))  # checkpoints/policy-v00000.pt
    policy = LoopPolicy(trainer, [])

    start, _ = _frame("A1", 0)
    start = start._replace(stamp_ns=500, seq=7)
    final = start._replace(stamp_ns=2_000, seq=8, rgb=np.full_like(start.rgb, 40))
    calibration = load_camera_calibration(config.grasp.calibration_path)  # type: ignore[arg-type]
    with build_segmenter(config.perception.segmentation, calibration) as segmenter:
        targets = PerceptionGraspTargets(segmenter, calibration, config.perception)
        target = targets.grasp_target(cast("Robot", None), start)
    index = 1
    action = policy.sample(start.rgb, start.depth_m, policy_rng(MANIFEST.seed, index))
    monitor = SafetyMonitor(THRESHOLDS_A)
    currents = _currents(7.5)
    trips = tuple(dict.fromkeys(e for e in map(monitor.check, currents) if e is not None))  # latched
    assert len(trips) == 1

    with FlightRecorder(RecorderConfig(record="on")) as recorder:
        recorder.safety_limits(THRESHOLDS_A)  # what Robot.attach_tap hands it
        recorder.trial_started(run_dir=run_dir, run_id=MANIFEST.run_id, trial_index=index, stamp_ns=0)
        recorder.camera_frame(start)
        recorder.event(
            start.stamp_ns, "grasp_target", {"frame_seq": start.seq, "view": 0, **target._asdict()}
        )
        for sample in currents:
            recorder.joint_currents(sample)
        recorder.camera_frame(final)
        recorder.event(
            final.stamp_ns, "final_frame", {"frame_seq": final.seq}
        )  # what the trial tells the taps
        record = dataclasses.replace(
            make_record(index, tripped=True),
            start_rgb=start.rgb,
            start_depth_m=start.depth_m,
            final_rgb=final.rgb.copy(),
            action=action,
            grasp_target=target,
            safety_events=trips,
        )
        bags = recorder.trial_ended(record)
    store.write_trial(dataclasses.replace(record, bags=bags))
    return Recorded(config_path, run_dir, run_dir / bags[0], final.stamp_ns)


def test_the_bag_names_the_run_folder_the_thresholds_and_the_final_frame(recorded: Recorded) -> None:
    trial = read_trial(recorded.bag)
    assert trial.thresholds_a == THRESHOLDS_A
    assert trial.custom["owmm.run_dir"] == str(recorded.run_dir)
    final = trial.first("final_frame")
    assert final is not None
    assert (final.stamp_ns, final.body["frame_seq"]) == (recorded.final_stamp_ns, 8)


def test_replaying_with_the_run_s_config_makes_every_decision_the_same(
    recorded: Recorded, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(["--config", str(recorded.config), "replay", str(recorded.bag)])
    out = capsys.readouterr().out
    assert status == 0, out
    assert "DIFFERS" not in out
    for decision in ("safety: first current trip", "perception: view 0", "policy: sample", "reward"):
        assert f"SAME            {decision}" in out, out


def test_one_replay_runs_the_current_monitor_over_the_bag_once(
    recorded: Recorded, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    calls = []
    monitor_trips = r.monitor_trips

    def counted(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return monitor_trips(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(r, "monitor_trips", counted)
    assert main(["--config", str(recorded.config), "replay", str(recorded.bag)]) == 0, capsys.readouterr().out
    assert len(calls) == 1


def test_other_thresholds_make_the_trip_differ_and_the_command_exit_1(
    recorded: Recorded, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    thresholds = tmp_path / "thresholds.toml"
    thresholds.write_text(
        'schema_version = 1\narm = "xarm6"\nthresholds_a = [8.0, 8.0, 8.0, 8.0, 8.0, 8.0]\n'
        'margin = 1.5\nsource = "test"\n'
    )
    argv = ["--config", str(recorded.config), "replay", str(recorded.bag), "--thresholds", str(thresholds)]
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "DIFFERS         safety: first current trip" in out
    assert "DIFFERS         reward" in out  # no trip replayed: -1 from safety was not earned


def test_privileged_grasp_targets_are_reported_not_replayable(
    recorded: Recorded, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["replay", str(recorded.bag)]) == 0  # the default config: privileged targets
    out = capsys.readouterr().out
    assert "NOT REPLAYABLE  perception: view 0" in out
    assert "grasp.source = 'privileged'" in out


def _trial(*events: Event, currents: tuple[JointCurrents, ...] = ()) -> RecordedTrial:
    return RecordedTrial(paths=(), custom={}, events=events, currents=currents)


def test_each_run_of_over_limit_reports_is_one_trip_at_its_first_report() -> None:
    currents = _currents(7.5) + [JointCurrents(5_000 + k, (1.0, 1.0, 9.0, 1.0, 1.0, 1.0)) for k in range(3)]
    trips = r.monitor_trips(currents, THRESHOLDS_A)
    assert [(t.stamp_ns, t.joint, t.value_a) for t in trips] == [(1_300, 2, 7.5), (5_000, 2, 9.0)]


def test_only_the_trips_before_i_f_decide_the_reward_a_close_trip_after_it_does_not() -> None:
    # I_f at 3,000 ns; the close, after the reward, trips at 5,000 ns.
    currents = _currents(7.5) + [JointCurrents(5_000 + k, (1.0, 1.0, 9.0, 1.0, 1.0, 1.0)) for k in range(3)]
    trips = r.monitor_trips(currents, THRESHOLDS_A)
    with_i_f = _trial(Event(3_000, "final_frame", {"frame_seq": 2}))
    assert [t.stamp_ns for t in r.trips_before_reward(with_i_f, trips)] == [1_300]
    assert r.trips_before_reward(_trial(), trips) == trips  # no I_f (a failed trial): every trip
    reward = Event(6_000, "reward", {"value": 0, "source": "terminal"})
    answered = _trial(Event(3_000, "final_frame", {"frame_seq": 2}), reward)
    close_trip_only = trips[1:]
    (decision,) = r.replay_reward(answered, len(r.trips_before_reward(answered, close_trip_only)), None)
    assert decision.verdict == "not replayable"  # the operator's 0 stands: the close's trip is its own


@pytest.mark.parametrize(
    ("source", "why"), [("sim", "sim oracle"), ("terminal", "operator"), ("button", "operator")]
)
def test_a_reward_no_offline_function_gives_is_not_replayable(source: str, why: str) -> None:
    trial = _trial(Event(10, "reward", {"value": 1, "source": source, "reason": ""}))
    (decision,) = r.replay_reward(trial, 0, None)
    assert decision.verdict == "not replayable"
    assert why in decision.why


def test_a_clip_reward_is_scored_again_on_the_final_frame() -> None:
    frame = RGBDFrame(
        5, 0, np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), _frame("A1", 0)[0][4]
    )
    trial = dataclasses.replace(
        _trial(
            Event(5, "final_frame", {"frame_seq": 3}), Event(10, "reward", {"value": 1, "source": "clip"})
        ),
        frames={5: frame},
    )
    seen: list[int] = []

    def score(f: RGBDFrame) -> tuple[int | None, str]:
        seen.append(f.seq)
        return 0, "closed"

    (decision,) = r.replay_reward(trial, 0, score)
    assert seen == [3]
    assert decision.verdict == "differs"


def test_a_bag_without_thresholds_reports_the_trip_not_replayable() -> None:
    trial = _trial(currents=tuple(_currents(7.5)))
    (decision,) = r.replay_safety(trial, None)
    assert decision.verdict == "not replayable"
    assert "--thresholds" in decision.why


def test_a_rotated_bag_is_read_with_all_its_splits(tmp_path: Path) -> None:
    config = RecorderConfig(record="on", chunk_bytes=1024, max_bag_bytes=8 * 1024, queue_messages=10_000)
    with FlightRecorder(config) as recorder:
        recorder.trial_started(run_dir=tmp_path, run_id="r", trial_index=0, stamp_ns=0)
        for k in range(500):
            recorder.joint_currents(JointCurrents(k + 1, (float(k),) * 6))
        bags = recorder.trial_ended(make_record(0))
    assert len(bags) > 1
    for bag in (bags[0], bags[-1]):
        assert len(read_trial(tmp_path / bag).currents) == 500
