"""The replay tier: `owmm replay` (the real CLI, in a subprocess) on every committed recorded fixture
(harness/fixtures/recorded, made by `python -m harness.record_fixtures` on the simulated robot and by
`python -m harness.record_shims_fixture` against the firmware shims) makes the recorded decisions
again; a bag whose recorded decision was altered is reported (exit 1). Needs no vcan and no devices.

A change that alters a decision on purpose re-records the fixtures in the same commit
(docs/recorder.md)."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from agent.recorder.messages import typestore
from agent.recorder.read import read_trial
from agent.trials import TrialStore
from harness import record_shims_fixture
from harness.record_fixtures import SCENARIOS

pytestmark = pytest.mark.replay

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "harness/fixtures/recorded"
MAX_TOTAL_BYTES = 20 * 1024 * 1024
_REPLAY_TIMEOUT_S = 180


@dataclass(frozen=True)
class Expected:
    """What a fixture must replay as SAME, and what it must report not replayable (and nothing else)."""

    same: tuple[str, ...]
    not_replayable: tuple[str, ...] = ()


_PERCEPTION_REFUSED = tuple(f"perception: view {v} frame {k}" for v in range(3) for k in (1, 2, 3))
EXPECTED = {
    # The sim oracle reads the simulator, not I_f: its reward is never replayable.
    "success": Expected(
        (
            "safety: first current trip",
            "safety: current trips",
            "perception: view 0 frame 1",
            "policy: sample",
        ),
        ("reward",),
    ),
    "safety_trip": Expected(
        (
            "safety: first current trip",
            "safety: current trips",
            "perception: view 0 frame 1",
            "policy: sample",
            "reward",
        )
    ),
    # A failed trial: the policy sampled nothing, the loop gave 0.
    "perception_refusal": Expected(
        ("safety: first current trip", "safety: current trips", *_PERCEPTION_REFUSED, "reward")
    ),
    # The whole agent on the hardware backend against the shims, with joint 2's limit under the pull's
    # load: the trip, and -1 from safety.
    "shims_safety_trip": Expected(
        (
            "safety: first current trip",
            "safety: current trips",
            "perception: view 0 frame 1",
            "policy: sample",
            "reward",
        )
    ),
    "vo_dropout": Expected(
        (
            "safety: first current trip",
            "safety: current trips",
            "perception: view 0 frame 1",
            "policy: sample",
        ),
        ("reward",),
    ),
}


def _bag(name: str) -> Path:
    (bag,) = (FIXTURES / name / "run/bags").iterdir()
    return bag


def _start_replay(config: Path, bag: Path, run_dir: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    argv = [
        sys.executable,
        "-m",
        "agent",
        "--config",
        str(config),
        "replay",
        str(bag),
        "--run-dir",
        str(run_dir),
    ]
    return subprocess.Popen(
        argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@dataclass(frozen=True)
class Replayed:
    returncode: int
    stdout: str
    stderr: str


def _finish(process: subprocess.Popen[str]) -> Replayed:
    try:
        out, err = process.communicate(timeout=_REPLAY_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return Replayed(process.returncode, out, err)


def _replay(config: Path, bag: Path, run_dir: Path) -> Replayed:
    return _finish(_start_replay(config, bag, run_dir))


@pytest.fixture(scope="module")
def replayed() -> dict[str, Replayed]:
    """`owmm replay` on every committed fixture, the processes run side by side (each one's start,
    importing torch and the agent, is most of its time)."""
    started = {
        name: _start_replay(FIXTURES / name / "config.toml", _bag(name), FIXTURES / name / "run")
        for name in sorted(EXPECTED)
    }
    return {name: _finish(process) for name, process in started.items()}


def _verdicts(out: str) -> dict[str, str]:
    """Decision name -> verdict, from the command's output (`VERDICT<pad>name` lines)."""
    verdicts = {}
    for line in out.splitlines():
        for verdict in ("SAME", "DIFFERS", "NOT REPLAYABLE"):
            if line.startswith(verdict + " "):
                verdicts[line[len(verdict) :].strip()] = verdict
    return verdicts


def test_every_scenario_of_the_recorder_script_is_committed_and_has_its_expectations() -> None:
    committed = {p.name for p in FIXTURES.iterdir() if p.is_dir()}
    recorders = {s.name for s in SCENARIOS} | {s.name for s in record_shims_fixture.SCENARIOS}
    assert committed == recorders == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_replaying_a_committed_fixture_makes_the_same_decisions(
    name: str, replayed: dict[str, Replayed]
) -> None:
    result = replayed[name]
    assert result.returncode == 0, result.stdout + result.stderr
    verdicts = _verdicts(result.stdout)
    expected = EXPECTED[name]
    want = dict.fromkeys(expected.same, "SAME") | dict.fromkeys(expected.not_replayable, "NOT REPLAYABLE")
    assert verdicts == want, result.stdout


def _trial(name: str):  # type: ignore[no-untyped-def]
    return TrialStore.open_existing(FIXTURES / name / "run").load_trial(0)


def test_the_fixtures_are_the_scenarios_they_are_named_after() -> None:
    success, trip, refusal = _trial("success"), _trial("safety_trip"), _trial("perception_refusal")
    assert (success.reward, success.reward_source, success.safety_events) == (1, "sim", ())
    assert (trip.reward, trip.reward_source, len(trip.safety_events)) == (-1, "safety", 1)
    assert trip.safety_events[0].joint is not None  # a current trip, which the replay re-makes
    assert refusal.failure is not None
    assert refusal.failure.kind == "no_grasp_target"


@pytest.mark.parametrize("name", [s.name for s in record_shims_fixture.SCENARIOS])
def test_the_shims_fixtures_were_recorded_over_the_wire_by_the_hardware_backend(name: str) -> None:
    recorded = json.loads((FIXTURES / name / "recorded.json").read_text())
    assert recorded["can_interface"] in ("udp_multicast", "socketcan")
    # The Ranger's frames both ways (the 0x111 motion command sent, the 0x221 motion state received)
    # and the arm's joint states from the mock's reports.
    with Reader(_bag(name)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        store = typestore()
        ids = {
            (frame.id, frame.is_tx)
            for c, _, raw in reader.messages()
            if c.topic == "/can/frames"
            for frame in [store.deserialize_cdr(raw, c.msgtype)]
        }
    assert counts["/arm/joint_states"] > 0
    assert counts["/can/frames"] > 0
    assert (0x111, True) in ids
    assert (0x221, False) in ids


def test_the_shims_fixture_is_the_scenario_it_is_named_after() -> None:
    tripped = _trial("shims_safety_trip")
    assert (tripped.reward, tripped.reward_source, len(tripped.safety_events)) == (-1, "safety", 1)
    assert tripped.safety_events[0].joint == 1  # joint 2, counted from 0
    # The close after the trip tripped too, and the operator (the terminal) confirmed it closed.
    assert tripped.close is not None
    assert tripped.close.safety_events
    assert tripped.close.method == "operator"


def _t265_gaps_s(name: str) -> list[float]:
    with Reader(_bag(name)) as reader:
        stamps = [t for c, t, _ in reader.messages() if c.topic == "/t265/odom"]
    return [(b - a) / 1e9 for a, b in itertools.pairwise(stamps)]


def test_the_vo_dropout_fixture_has_t265_gaps_the_success_fixture_does_not() -> None:
    # While the arm works nobody polls the T265 (one long gap in every trial); beyond that, the
    # dropout fixture's T265 falls silent again and again during the base's motion.
    short_gaps = [g for g in _t265_gaps_s("vo_dropout") if 0.25 < g < 5.0]
    assert len(short_gaps) >= 3
    assert not [g for g in _t265_gaps_s("success") if 0.25 < g < 5.0]


def _altered_copy(tmp_path: Path, name: str) -> tuple[Path, Path]:
    """The fixture's run folder copied, its bag rewritten with the recorded action's first parameter
    changed: the bag now claims a decision the policy did not make."""
    run_dir = tmp_path / "run"
    shutil.copytree(FIXTURES / name / "run", run_dir, ignore=shutil.ignore_patterns("bags"))
    source = _bag(name)
    target = run_dir / "bags" / source.name
    target.parent.mkdir()
    store = typestore()
    altered = 0
    with Reader(source) as reader, Writer(target, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for key, value in read_trial(source).custom.items():
            writer.set_custom_data(key, value)
        connections = {
            c.id: writer.add_connection(c.topic, c.msgtype, typestore=store) for c in reader.connections
        }
        for connection, stamp_ns, recorded in reader.messages():
            raw = recorded
            if connection.topic == "/owmm/events":
                msg = store.deserialize_cdr(raw, connection.msgtype)
                if msg.kind == "action":
                    body = json.loads(msg.json)
                    body["params"][0] = -body["params"][0]
                    msg.json = json.dumps(body, sort_keys=True)
                    raw = store.serialize_cdr(msg, connection.msgtype)
                    altered += 1
            writer.write(connections[connection.id], stamp_ns, raw)
    assert altered == 1
    return run_dir, target


def test_an_altered_recorded_decision_is_reported_and_the_command_exits_1(tmp_path: Path) -> None:
    run_dir, bag = _altered_copy(tmp_path, "success")
    result = _replay(FIXTURES / "success/config.toml", bag, run_dir)
    assert result.returncode == 1, result.stdout + result.stderr
    verdicts = _verdicts(result.stdout)
    assert verdicts["policy: sample"] == "DIFFERS"
    assert verdicts["perception: view 0 frame 1"] == "SAME"  # only the altered decision differs


def _mcap_files() -> list[Path]:
    return sorted(FIXTURES.glob("*/run/bags/*/*.mcap"))


def test_every_committed_bag_opens_in_the_independent_mcap_reader() -> None:
    files = _mcap_files()
    assert len(files) == len(EXPECTED)
    for path in files:
        with path.open("rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None, path
            topics = {c.topic for c in summary.channels.values()}
            assert {"/owmm/events", "/arm/joint_states", "/camera/color/image_raw"} <= topics, path
            schemas = {s.name for s in summary.schemas.values()}
            assert "owmm_msgs/msg/Event" in schemas, path
            count = sum(1 for _ in reader.iter_messages())
        assert count == summary.statistics.message_count > 0, path


def test_the_committed_fixtures_stay_under_20_mib() -> None:
    total = sum(f.stat().st_size for f in FIXTURES.rglob("*") if f.is_file())
    assert 0 < total < MAX_TOTAL_BYTES, f"{total} B"
