"""`owmm replay`'s assembly: the decision makers of the run that recorded a bag, built from its config,
its run folder (the trial record, the seed, the checkpoint) and the bag, then `agent.recorder.replay`.

Whatever cannot be built (no run folder, no checkpoint, privileged grasp targets, a reward no offline
function gives) makes its decisions "not replayable" with the reason; nothing is guessed.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
from collections.abc import Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from agent.camera.interface import RGBDFrame
from agent.errors import AgentError, DataError
from agent.recorder import replay as r
from agent.recorder.read import RecordedTrial, read_trial
from agent.trials import TrialRecord, TrialStore

if TYPE_CHECKING:
    from agent.config import AgentConfig
    from agent.robot import Robot

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ReplayReport:
    bag: Path
    run_dir: Path | None
    decisions: tuple[r.Decision, ...]
    notes: tuple[str, ...] = ()

    @property
    def differs(self) -> bool:
        return r.differs(self.decisions)


def find_run_dir(bag: Path, trial: RecordedTrial, given: Path | None) -> Path | None:
    """The run folder: `given`, else the one the bag names, else the one the bag lies in (`bags/`)."""
    candidates = [given] if given is not None else []
    if "owmm.run_dir" in trial.custom:
        candidates.append(Path(trial.custom["owmm.run_dir"]))
    candidates.append(bag.resolve().parent.parent)
    return next((c for c in candidates if TrialStore.exists(c)), None)


def _record(run_dir: Path, trial: RecordedTrial, bag: Path) -> TrialRecord:
    index = trial.trial_index
    if index is None:
        raise DataError(f"{bag}: the bag does not name its trial (no owmm.trial_index)")
    record = TrialStore.open_existing(run_dir).load_trial(index)
    names = {Path(b).name for b in record.bags}
    if not names & {p.name for p in trial.paths}:
        raise DataError(f"{run_dir}: trial {index} names bags {sorted(names)}, not {bag.name}")
    return record


def replay_bag(
    bag: Path,
    config: AgentConfig,
    *,
    run_dir: Path | None = None,
    thresholds_path: Path | None = None,
) -> ReplayReport:
    """Every decision of the trial in `bag`, recorded and replayed (`config`: the run's config file)."""
    trial = read_trial(bag)
    notes: list[str] = []
    thresholds = trial.thresholds_a
    if thresholds_path is not None:
        from agent.arm.thresholds import load_thresholds  # noqa: PLC0415

        thresholds = load_thresholds(thresholds_path).thresholds_a
        notes.append(f"current thresholds from {thresholds_path}")
    found = find_run_dir(bag, trial, run_dir)
    record: TrialRecord | None = None
    seed: int | None = None
    if found is None:
        notes.append("no run folder found (give --run-dir): the policy's sample cannot be replayed")
    else:
        record = _record(found, trial, bag)
        seed = TrialStore.open_existing(found).manifest.seed
    trips = r.monitor_trips(trial.currents, thresholds) if thresholds is not None and trial.currents else None
    decisions = r.replay_safety(trial, thresholds, replayed=trips)
    replayed_trips = None if trips is None else len(r.trips_before_reward(trial, trips))
    with ExitStack() as stack:
        grasp, why_grasp = _grasp_function(config, stack)
        decisions += r.replay_perception(trial, grasp, why_grasp)
        sampler, why_policy = _sampler(config, found, record, seed, stack)
        decisions += r.replay_policy(trial, sampler, why_policy)
        score, why_reward = _score(config, trial, record, stack)
        decisions += r.replay_reward(trial, replayed_trips, score, why_reward)
    return ReplayReport(bag=bag, run_dir=found, decisions=tuple(decisions), notes=tuple(notes))


def _grasp_function(config: AgentConfig, stack: ExitStack) -> tuple[r.GraspFunction | None, str]:
    if config.grasp.source == "privileged":
        return None, "grasp.source = 'privileged': the simulator's geometry, not the frame"
    if config.grasp.calibration_path is None:
        return None, "grasp.calibration_path is not set in the config"
    from agent.adapters import PerceptionGraspTargets  # noqa: PLC0415 (heavy; only when replayed)
    from agent.perception.calibration_files import load_camera_calibration  # noqa: PLC0415
    from agent.perception.service import build_segmenter  # noqa: PLC0415

    calibration = load_camera_calibration(config.grasp.calibration_path)
    segmenter = stack.enter_context(build_segmenter(config.perception.segmentation, calibration))
    targets = PerceptionGraspTargets(segmenter, calibration, config.perception)
    # The run's own grasp source; its grasp_target reads only the frame, never the robot.
    no_robot = cast("Robot", None)
    return (lambda frame: targets.grasp_target(no_robot, frame)), ""


def _sampler(
    config: AgentConfig,
    run_dir: Path | None,
    record: TrialRecord | None,
    seed: int | None,
    stack: ExitStack,
) -> tuple[r.Sampler | None, str]:
    if run_dir is None or record is None or seed is None or record.action is None:
        return None, "no trial record (the run folder was not found: give --run-dir)"
    from agent.loop.config import policy_rng  # noqa: PLC0415
    from agent.policy.checkpoints import CheckpointStore  # noqa: PLC0415
    from agent.policy.loop_adapter import LoopPolicy  # noqa: PLC0415
    from agent.policy.trainer import PolicyTrainer  # noqa: PLC0415

    version = record.action.policy_version
    checkpoint = CheckpointStore(run_dir / "checkpoints").path(version)
    if not checkpoint.is_file():
        return None, f"the run's checkpoint of version {version} is gone ({checkpoint})"
    # A trainer in a scratch folder: the run's own folder is never written by a replay.
    scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="owmm-replay-")))
    try:
        trainer = PolicyTrainer(config.policy, config.trainer, scratch, init_checkpoint=checkpoint)
    except AgentError as err:
        return None, f"the policy cannot be built from {checkpoint}: {err}"
    policy = LoopPolicy(trainer, [])
    index = record.trial_index

    def sample(frame: RGBDFrame) -> Mapping[str, Any]:
        action = policy.sample(frame.rgb, frame.depth_m, policy_rng(seed, index))
        return dataclasses.asdict(action)

    return sample, ""


def _score(
    config: AgentConfig, trial: RecordedTrial, record: TrialRecord | None, stack: ExitStack
) -> tuple[r.RewardFunction | None, str]:
    event = trial.first("reward")
    if event is None or event.body.get("source") != "clip":
        return None, ""  # replay_reward says why for the other sources
    if config.reward.clip.model_path is None:
        return None, "reward.clip.model_path is not set in the config"
    from agent.rewards.clip import ClipRewardSource  # noqa: PLC0415
    from agent.rewards.interface import RewardRequest  # noqa: PLC0415

    source = stack.enter_context(ClipRewardSource(config.reward.clip))
    object_id = record.object_id if record is not None else ""
    index = trial.trial_index or 0

    def score(frame: RGBDFrame) -> tuple[int | None, str]:
        request = RewardRequest(trial_index=index, object_id=object_id, final_rgb=frame.rgb)
        outcome = source.get_reward(request)
        return outcome.value, outcome.reason

    return score, ""
