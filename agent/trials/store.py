"""The durable, browseable store of one adaptation run; a `kill -9` anywhere loses at most the trial
in flight.

Layout (every JSON body carries its own sha256; every file is fsync'd before it is renamed into place):

    runs/<run_id>/manifest.json          what the run is (written once, last step of creation)
    runs/<run_id>/state.json             progress: trials done, updates done, policy version, next pose
    runs/<run_id>/trials/000012/         one folder per trial, renamed into place complete:
        record.json, I_s.png, I_f.png, I_s_depth.npy (float32 metres, when the camera gave depth)
    runs/<run_id>/updates/000001.json    one record per policy update (the update's commit point)
    runs/<run_id>/checkpoints/           the policy's own checkpoints, one per version

Commit order: trial folder, then state; policy checkpoint, then update record, then state. The files
are the truth and `state.json` follows them: `recover()` advances a state that lags (a trial or an
update committed just before a crash) and refuses, as `DataError`, a state that runs ahead of them.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from agent.errors import DataError
from agent.safety import SafetyEvent
from agent.storage import atomic_write_bytes, fsync_dir
from agent.trials.record import (
    ClosePlan,
    CloseReport,
    PhaseTiming,
    ResetReport,
    RewardCorrection,
    SampledAction,
    TrialFailure,
    TrialRecord,
    TrialSummary,
)
from agent.types import GraspTarget, Pose2D, PrimitiveType

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
_TRIAL_DIR = re.compile(r"^\d{6}$")
_UPDATE_FILE = re.compile(r"^(\d{6})\.json$")
RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")  # a run's id is its folder's name


@dataclass(frozen=True, kw_only=True)
class RunManifest:
    """What a run is; a resumed run must match it exactly (`DataError` otherwise)."""

    run_id: str
    object_id: str
    iterations: int
    rollouts_per_iteration: int
    seed: int
    reward_kind: str
    initial_policy_version: int
    nominal_start_pose: Pose2D

    def __post_init__(self) -> None:
        if not RUN_ID.fullmatch(self.run_id):
            raise ValueError(f"run_id {self.run_id!r}: letters, digits, '.', '_', '-' only")
        if self.iterations < 1 or self.rollouts_per_iteration < 1:
            raise ValueError("iterations and rollouts_per_iteration must be >= 1")

    @property
    def total_trials(self) -> int:
        return self.iterations * self.rollouts_per_iteration


@dataclass(frozen=True, kw_only=True)
class RunState:
    """Progress. `trials_done` trials (indices 0..trials_done-1) and `updates_done` updates are
    committed; `in_flight_trial` is set while a trial runs, so a resume knows one was lost."""

    trials_done: int
    updates_done: int
    policy_version: int
    next_start_pose: Pose2D
    in_flight_trial: int | None = None


@dataclass(frozen=True, kw_only=True)
class UpdateRecord:
    """One policy update after iteration `iteration`; `skipped` when no trial of it that ran (not a
    failed trial) had a reward; `refused` (why) when the update went NaN or inf and was not kept. A
    skipped or refused update has `to_version == from_version`."""

    iteration: int
    from_version: int
    to_version: int
    trial_indices: tuple[int, ...]
    skipped: bool
    duration_s: float
    wall_time_ns: int
    refused: str | None = None


@dataclass(frozen=True)
class Recovery:
    """What `recover()` found: the reconciled state, and the index of a trial that was in flight and
    lost (None when the run stopped between trials)."""

    state: RunState
    lost_trial: int | None
    repaired: tuple[str, ...]


class TrialStore:
    """One run folder. `create()` a new run or `open_existing()` one to resume; not thread-safe."""

    def __init__(self, run_dir: Path, manifest: RunManifest) -> None:
        self.run_dir = run_dir
        self.manifest = manifest

    # ---- creation and opening

    @classmethod
    def create(cls, run_dir: Path, manifest: RunManifest) -> TrialStore:
        """Make an empty run. The manifest is written last: a folder without one is an unfinished
        creation and is made again."""
        if (run_dir / "manifest.json").exists():
            raise DataError(f"{run_dir}: a run already exists here; resume it or choose another folder")
        cls.require_no_orphans(run_dir)
        for sub in ("trials", "updates", "checkpoints"):
            (run_dir / sub).mkdir(parents=True, exist_ok=True)
        fsync_dir(run_dir.parent)  # the run folder's own entry; state and manifest fsync run_dir itself
        store = cls(run_dir, manifest)
        store.write_state(
            RunState(
                trials_done=0,
                updates_done=0,
                policy_version=manifest.initial_policy_version,
                next_start_pose=manifest.nominal_start_pose,
            )
        )
        _write_json(run_dir / "manifest.json", {"kind": "owmm-run", **_manifest_to_json(manifest)})
        log.info("created run %s in %s", manifest.run_id, run_dir)
        return store

    @staticmethod
    def require_no_orphans(run_dir: Path) -> None:
        """`DataError` if `run_dir` has no manifest but holds trials or updates: records without the
        manifest that says whose they are. Adopting them under a new run's object and settings would
        mix two runs' data without a trace."""
        orphans = _committed_entries(run_dir)
        if orphans and not (run_dir / "manifest.json").exists():
            raise DataError(
                f"{run_dir}: {orphans} but no manifest.json: not a run to adopt; "
                "restore its manifest.json or choose another folder"
            )

    @classmethod
    def exists(cls, run_dir: Path) -> bool:
        return (run_dir / "manifest.json").is_file()

    @classmethod
    def open_existing(cls, run_dir: Path) -> TrialStore:
        body = _read_json(run_dir / "manifest.json")
        try:
            manifest = _manifest_from_json(body)
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{run_dir}/manifest.json: malformed: {err}") from err
        return cls(run_dir, manifest)

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    def trial_dir(self, index: int) -> Path:
        return self.run_dir / "trials" / f"{index:06d}"

    # ---- state

    def read_state(self) -> RunState:
        body = _read_json(self.run_dir / "state.json")
        try:
            in_flight = body["in_flight_trial"]
            return RunState(
                trials_done=int(body["trials_done"]),
                updates_done=int(body["updates_done"]),
                policy_version=int(body["policy_version"]),
                next_start_pose=Pose2D(*(float(v) for v in body["next_start_pose"])),
                in_flight_trial=None if in_flight is None else int(in_flight),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{self.run_dir}/state.json: malformed: {err}") from err

    def write_state(self, state: RunState) -> None:
        _write_json(
            self.run_dir / "state.json",
            {
                "trials_done": state.trials_done,
                "updates_done": state.updates_done,
                "policy_version": state.policy_version,
                "next_start_pose": list(state.next_start_pose),
                "in_flight_trial": state.in_flight_trial,
            },
        )

    # ---- trials

    def write_trial(self, record: TrialRecord) -> Path:
        """Commit one trial: write its files into a hidden folder, fsync them, rename it into place."""
        if record.run_id != self.manifest.run_id:
            raise DataError(f"trial {record.trial_index} belongs to run {record.run_id!r}")
        final = self.trial_dir(record.trial_index)
        if final.exists():
            raise DataError(f"{final}: trial {record.trial_index} is already recorded; not counting it twice")
        tmp = final.with_name(f".{final.name}.tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        files = {"I_s.png": _png(record.start_rgb)}
        if record.start_depth_m is not None:
            files["I_s_depth.npy"] = _npy(record.start_depth_m)
        if record.final_rgb is not None:
            files["I_f.png"] = _png(record.final_rgb)
        body = _record_to_json(record, {name: _sha256(data) for name, data in files.items()})
        files["record.json"] = _checked_json_bytes(body)
        for name, data in files.items():
            with (tmp / name).open("wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        fsync_dir(tmp)
        os.rename(tmp, final)
        fsync_dir(final.parent)
        return final

    def correct_reward(self, index: int, reward: int, *, wall_time_ns: int, source: str) -> TrialRecord:
        """Give committed trial `index` the reward `reward`, recorded as a correction (the original
        kept), and return the new record. Only record.json changes, replaced atomically: a crash leaves
        the old record or the new one. Whether the correction may still be made (no update has used
        the trial) is the caller's rule (`agent.loop.corrections`). `DataError` if the record refuses it."""
        folder = self.trial_dir(index)
        old = self.load_trial(index)  # verifies the images the file list names
        record = old.with_corrected_reward(reward, wall_time_ns=wall_time_ns, source=source)
        listed = _read_json(folder / "record.json")["files"]
        atomic_write_bytes(folder / "record.json", _checked_json_bytes(_record_to_json(record, dict(listed))))
        return record

    def trial_indices(self) -> list[int]:
        folder = self.run_dir / "trials"
        if not folder.is_dir():
            return []
        return sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and _TRIAL_DIR.match(p.name))

    def load_trial(self, index: int) -> TrialRecord:
        """Read and verify one trial (checksums of the record and both images); `DataError` if bad."""
        folder = self.trial_dir(index)
        body = _read_json(folder / "record.json")
        images: dict[str, npt.NDArray[np.uint8] | None] = {}
        listed = body.get("files")
        if not isinstance(listed, dict):
            raise DataError(f"{folder}/record.json: no file list")
        for name in ("I_s.png", "I_f.png"):
            expected = listed.get(name)
            if expected is None:
                images[name] = None
                continue
            images[name] = _unpng(self._verified(folder / name, expected), folder / name)
        start = images["I_s.png"]
        if start is None:
            raise DataError(f"{folder}: I_s.png is not listed in record.json")
        depth = None
        if "I_s_depth.npy" in listed:
            depth = _unnpy(self._verified(folder / "I_s_depth.npy", listed["I_s_depth.npy"]), folder)
        try:
            return _record_from_json(body, start, depth, images["I_f.png"])
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{folder}/record.json: malformed: {err}") from err

    @staticmethod
    def _verified(path: Path, expected: object) -> bytes:
        try:
            data = path.read_bytes()
        except OSError as err:
            raise DataError(f"{path}: missing: {err}") from err
        if _sha256(data) != expected:
            raise DataError(f"{path}: checksum mismatch")
        return data

    def check_trial(self, index: int) -> None:
        """`DataError` unless trial `index`'s record and every file it lists match their checksums and
        the record reads: what `load_trial` checks, without decoding the images."""
        folder = self.trial_dir(index)
        listed = _read_json(folder / "record.json").get("files")
        if not isinstance(listed, dict) or "I_s.png" not in listed:
            raise DataError(f"{folder}/record.json: no file list naming I_s.png")
        for name, expected in sorted(listed.items()):
            self._verified(folder / name, expected)
        self.summary(index)

    def damaged(self) -> dict[int, str]:
        """Every damaged trial, by index, with what is wrong; the others are not affected."""
        found: dict[int, str] = {}
        for index in self.trial_indices():
            try:
                self.check_trial(index)
            except DataError as err:
                found[index] = str(err)
        return found

    def verify(self) -> None:
        """`DataError` naming every damaged trial and update record: run before the robot moves, so a
        corrupt record stops a resume at once instead of after the trials that need it."""
        problems = [f"trial {i}: {why}" for i, why in self.damaged().items()]
        try:
            self.updates()
        except DataError as err:
            problems.append(str(err))
        if problems:
            raise DataError(f"{self.run_dir}: {len(problems)} damaged record(s): " + "; ".join(problems))

    def load_trials(self, indices: Sequence[int]) -> list[TrialRecord]:
        return [self.load_trial(i) for i in indices]

    def summary(self, index: int) -> TrialSummary:
        """The listing fields of one trial, from record.json only."""
        body = _read_json(self.trial_dir(index) / "record.json")
        try:
            failure = body.get("failure")  # absent in records written before failed trials were kept
            action = body["action"]
            version = action["policy_version"] if failure is None else failure["policy_version"]
            return TrialSummary(
                trial_index=int(body["trial_index"]),
                iteration=int(body["iteration"]),
                rollout=int(body["rollout"]),
                object_id=str(body["object_id"]),
                reward=body["reward"],
                reward_source=str(body["reward_source"]),
                safety_trips=len(body["safety_events"]),
                policy_version=int(version),
                types=() if action is None else tuple(action["types"]),
                duration_s=(int(body["ended_ns"]) - int(body["started_ns"])) * 1e-9,
                failure=None if failure is None else failure["kind"],
                close=body["close"]["method"] if body.get("close") else None,
            )
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{self.trial_dir(index)}/record.json: malformed: {err}") from err

    def summaries(self) -> Iterator[TrialSummary]:
        for index in self.trial_indices():
            yield self.summary(index)

    # ---- updates

    def write_update(self, update: UpdateRecord) -> None:
        path = self.run_dir / "updates" / f"{update.iteration:06d}.json"
        if path.exists():
            raise DataError(f"{path}: update {update.iteration} is already recorded")
        _write_json(
            path,
            {
                "iteration": update.iteration,
                "from_version": update.from_version,
                "to_version": update.to_version,
                "trial_indices": list(update.trial_indices),
                "skipped": update.skipped,
                "duration_s": update.duration_s,
                "wall_time_ns": update.wall_time_ns,
                "refused": update.refused,
            },
        )

    def updates(self) -> list[UpdateRecord]:
        folder = self.run_dir / "updates"
        found: list[UpdateRecord] = []
        if not folder.is_dir():
            return found
        for path in sorted(folder.iterdir()):
            if not _UPDATE_FILE.match(path.name):
                continue
            body = _read_json(path)
            try:
                found.append(
                    UpdateRecord(
                        iteration=int(body["iteration"]),
                        from_version=int(body["from_version"]),
                        to_version=int(body["to_version"]),
                        trial_indices=tuple(int(i) for i in body["trial_indices"]),
                        skipped=bool(body["skipped"]),
                        duration_s=float(body["duration_s"]),
                        wall_time_ns=int(body["wall_time_ns"]),
                        # absent before refused updates were recorded
                        refused=None if body.get("refused") is None else str(body["refused"]),
                    )
                )
            except (KeyError, TypeError, ValueError) as err:
                raise DataError(f"{path}: malformed: {err}") from err
        return found

    # ---- resume

    def recover(self) -> Recovery:
        """Clean what a crash left, check the records, and bring `state.json` level with them."""
        repaired = self._remove_torn_files()
        state = self.read_state()
        indices = self.trial_indices()
        n = len(indices)
        if indices != list(range(n)):
            raise DataError(f"{self.run_dir}: trial folders are not contiguous from 0: {indices}")
        updates = self.updates()
        u = len(updates)
        if [up.iteration for up in updates] != list(range(u)):
            raise DataError(f"{self.run_dir}: update records are not 0..{u - 1}")
        per = self.manifest.rollouts_per_iteration
        if n > self.manifest.total_trials or u > self.manifest.iterations:
            raise DataError(f"{self.run_dir}: more trials or updates than the manifest allows")
        if n > (u + 1) * per:
            raise DataError(f"{self.run_dir}: {n} trials recorded but only {u} updates before them")
        if u > n // per:
            raise DataError(f"{self.run_dir}: {u} updates recorded for only {n} trials")
        if state.trials_done > n or state.updates_done > u:
            raise DataError(
                f"{self.run_dir}: state.json claims {state.trials_done} trials and {state.updates_done}"
                f" updates but only {n} and {u} are recorded"
            )
        lost = (
            state.in_flight_trial
            if state.in_flight_trial is not None and state.in_flight_trial >= n
            else None
        )
        fixed = state
        if state.trials_done < n:
            last = self.load_trial(n - 1)
            fixed = replace(fixed, trials_done=n, next_start_pose=last.next_start_pose)
            repaired.append(f"state advanced to {n} trials (trial {n - 1} was committed before the crash)")
        if state.updates_done < u:
            fixed = replace(fixed, updates_done=u, policy_version=updates[-1].to_version)
            repaired.append(f"state advanced to {u} updates, policy version {updates[-1].to_version}")
        if fixed.in_flight_trial is not None:
            fixed = replace(fixed, in_flight_trial=None)
        if fixed != state:
            self.write_state(fixed)
        for line in repaired:
            log.warning("resume %s: %s", self.manifest.run_id, line)
        return Recovery(fixed, lost, tuple(repaired))

    def _remove_torn_files(self) -> list[str]:
        removed: list[str] = []
        # a trial folder holds a temporary file only when a reward correction was cut short
        trials = [self.trial_dir(i) for i in self.trial_indices()]
        for folder in (self.run_dir, self.run_dir / "trials", self.run_dir / "updates", *trials):
            if not folder.is_dir():
                continue
            for path in folder.iterdir():
                if not (path.name.startswith(".") and path.name.endswith(".tmp")):
                    continue
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink()
                removed.append(f"removed torn {path.relative_to(self.run_dir)}")
        return removed


# ---- encoding


def _png(rgb: npt.NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise DataError(f"cannot encode a {rgb.shape} image as PNG")
    return bytes(buf.tobytes())


def _unpng(data: bytes, where: Path) -> npt.NDArray[np.uint8]:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError(f"{where}: not a PNG image")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def _npy(depth: npt.NDArray[np.float32]) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(depth, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()


def _unnpy(data: bytes, where: Path) -> npt.NDArray[np.float32]:
    try:
        depth = np.load(io.BytesIO(data), allow_pickle=False)
    except (OSError, ValueError) as err:
        raise DataError(f"{where}/I_s_depth.npy: unreadable: {err}") from err
    return np.asarray(depth, dtype=np.float32)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _checked_json_bytes(body: dict[str, Any]) -> bytes:
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"))
    wrapped = {"format_version": FORMAT_VERSION, "sha256": _sha256(canonical.encode()), "body": body}
    return json.dumps(wrapped, indent=1, sort_keys=True).encode() + b"\n"


def _write_json(path: Path, body: dict[str, Any]) -> None:
    atomic_write_bytes(path, _checked_json_bytes(body))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        wrapped = json.loads(path.read_bytes())
    except FileNotFoundError as err:
        raise DataError(f"{path}: missing") from err
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: unreadable: {err}") from err
    if not isinstance(wrapped, dict) or wrapped.get("format_version") != FORMAT_VERSION:
        raise DataError(f"{path}: not a format-{FORMAT_VERSION} owmm record")
    body = wrapped.get("body")
    if not isinstance(body, dict):
        raise DataError(f"{path}: no body")
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"))
    if _sha256(canonical.encode()) != wrapped.get("sha256"):
        raise DataError(f"{path}: checksum mismatch")
    return body


def _committed_entries(run_dir: Path) -> str:
    """What in `run_dir` only a created run can have written ("" for none): trial folders, updates."""
    trials = run_dir / "trials"
    updates = run_dir / "updates"
    n_trials = sum(1 for p in trials.iterdir() if _TRIAL_DIR.match(p.name)) if trials.is_dir() else 0
    n_updates = sum(1 for p in updates.iterdir() if _UPDATE_FILE.match(p.name)) if updates.is_dir() else 0
    found = [f"{n} {what}" for n, what in ((n_trials, "trial folders"), (n_updates, "update records")) if n]
    return " and ".join(found)


def _manifest_to_json(m: RunManifest) -> dict[str, Any]:
    return {
        "run_id": m.run_id,
        "object_id": m.object_id,
        "iterations": m.iterations,
        "rollouts_per_iteration": m.rollouts_per_iteration,
        "seed": m.seed,
        "reward_kind": m.reward_kind,
        "initial_policy_version": m.initial_policy_version,
        "nominal_start_pose": list(m.nominal_start_pose),
    }


def _manifest_from_json(body: dict[str, Any]) -> RunManifest:
    return RunManifest(
        run_id=str(body["run_id"]),
        object_id=str(body["object_id"]),
        iterations=int(body["iterations"]),
        rollouts_per_iteration=int(body["rollouts_per_iteration"]),
        seed=int(body["seed"]),
        reward_kind=str(body["reward_kind"]),
        initial_policy_version=int(body["initial_policy_version"]),
        nominal_start_pose=Pose2D(*(float(v) for v in body["nominal_start_pose"])),
    )


def _action_to_json(a: SampledAction) -> dict[str, Any]:
    return {
        "types": [t.name for t in a.types],
        "grasp_offset": list(a.grasp_offset),
        "params": list(a.params),
        "log_prob_types": a.log_prob_types,
        "log_prob_params": a.log_prob_params,
        "policy_version": a.policy_version,
    }


def _record_to_json(r: TrialRecord, files: dict[str, str]) -> dict[str, Any]:
    g = r.grasp_target
    body: dict[str, Any] = {
        "run_id": r.run_id,
        "iteration": r.iteration,
        "rollout": r.rollout,
        "trial_index": r.trial_index,
        "object_id": r.object_id,
        "files": files,
        "action": None if r.action is None else _action_to_json(r.action),
        "grasp_target": None
        if g is None
        else {"p_base": list(g.p_base), "n_base": list(g.n_base), "source": g.source},
        "reward": r.reward,
        "reward_source": r.reward_source,
        "reward_reason": r.reward_reason,
        "safety_events": [e._asdict() for e in r.safety_events],
        "start_pose": list(r.start_pose),
        "reset": None
        if r.reset is None
        else {
            "goal": list(r.reset.goal),
            "reached": list(r.reset.reached),
            "error": list(r.reset.error),
            "covariance": list(r.reset.covariance),
            "ok": r.reset.ok,
            "detail": r.reset.detail,
        },
        "next_start_pose": list(r.next_start_pose),
        "started_ns": r.started_ns,
        "ended_ns": r.ended_ns,
        "wall_time_ns": r.wall_time_ns,
        "timings": [[t.phase, t.duration_s] for t in r.timings],
        "notes": list(r.notes),
        "bags": list(r.bags),
    }
    # Only a failed trial has the key, so a trial that ran keeps the format of before (its `bags` aside).
    if r.failure is not None:
        f = r.failure
        body["failure"] = {"kind": f.kind, "reason": f.reason, "policy_version": f.policy_version}
    if r.close is not None:
        c = r.close
        body["close"] = {
            "method": c.method,
            "scripted_ok": c.scripted_ok,
            "detail": c.detail,
            "duration_s": c.duration_s,
            "safety_events": [e._asdict() for e in c.safety_events],
            "operator_requests": c.operator_requests,
        }
    if r.corrections:  # absent when never corrected: the format of before
        body["corrections"] = [
            {
                "original": c.original,
                "corrected": c.corrected,
                "wall_time_ns": c.wall_time_ns,
                "source": c.source,
            }
            for c in r.corrections
        ]
    if r.close_plan is not None:
        plan = r.close_plan
        body["close_plan"] = {
            "hook_closed": list(plan.hook_closed),
            "grasp_offset": list(plan.grasp_offset),
            "view_distance": plan.view_distance,
        }
        for name in ("handle_closed", "handle_normal", "hook_released"):
            value = getattr(plan, name)
            if value is not None:  # absent: the format of before
                body["close_plan"][name] = list(value)
        if plan.hook_path:  # absent: none recorded, and the format of before
            # to 0.1 mm, well inside the arm's and the odometry's own error: some 100 points a trial
            body["close_plan"]["hook_path"] = [[round(v, 4) for v in point] for point in plan.hook_path]
        if plan.closed_front_m is not None:
            body["close_plan"]["closed_front_m"] = plan.closed_front_m
    return body


def _close_from_json(c: dict[str, Any] | None) -> CloseReport | None:
    if c is None:  # absent in records of trials that needed no close, and from before the close routine
        return None
    return CloseReport(
        method=c["method"],
        scripted_ok=None if c["scripted_ok"] is None else bool(c["scripted_ok"]),
        detail=str(c["detail"]),
        duration_s=float(c["duration_s"]),
        safety_events=tuple(SafetyEvent(**e) for e in c["safety_events"]),
        operator_requests=int(c["operator_requests"]),
    )


def _close_plan_from_json(c: dict[str, Any] | None) -> ClosePlan | None:
    if c is None:
        return None
    return ClosePlan(
        hook_closed=tuple(float(v) for v in c["hook_closed"]),  # type: ignore[arg-type]
        grasp_offset=tuple(float(v) for v in c["grasp_offset"]),  # type: ignore[arg-type]
        view_distance=float(c["view_distance"]),
        handle_closed=_floats(c.get("handle_closed")),  # type: ignore[arg-type]
        handle_normal=_floats(c.get("handle_normal")),  # type: ignore[arg-type]
        hook_released=_floats(c.get("hook_released")),  # type: ignore[arg-type]
        hook_path=tuple(tuple(float(v) for v in point) for point in c.get("hook_path", ())),  # type: ignore[misc]
        closed_front_m=None if c.get("closed_front_m") is None else float(c["closed_front_m"]),
    )


def _floats(values: Any) -> tuple[float, ...] | None:
    return None if values is None else tuple(float(v) for v in values)


def _pose(values: Any) -> Pose2D:
    x, y, yaw = (float(v) for v in values)
    return Pose2D(x, y, yaw)


def _record_from_json(
    b: dict[str, Any],
    start: npt.NDArray[np.uint8],
    start_depth: npt.NDArray[np.float32] | None,
    final: npt.NDArray[np.uint8] | None,
) -> TrialRecord:
    a = b["action"]
    g = b["grasp_target"]
    f = b.get("failure")  # absent in records written before failed trials were kept
    reset = b["reset"]
    return TrialRecord(
        run_id=str(b["run_id"]),
        iteration=int(b["iteration"]),
        rollout=int(b["rollout"]),
        trial_index=int(b["trial_index"]),
        object_id=str(b["object_id"]),
        start_rgb=start,
        start_depth_m=start_depth,
        final_rgb=final,
        action=None if a is None else _action_from_json(a),
        grasp_target=None
        if g is None
        else GraspTarget(
            tuple(float(v) for v in g["p_base"]),  # type: ignore[arg-type]
            tuple(float(v) for v in g["n_base"]),  # type: ignore[arg-type]
            str(g["source"]),
        ),
        reward=None if b["reward"] is None else int(b["reward"]),
        reward_source=str(b["reward_source"]),
        reward_reason=str(b["reward_reason"]),
        safety_events=tuple(SafetyEvent(**e) for e in b["safety_events"]),
        start_pose=_pose(b["start_pose"]),
        reset=None
        if reset is None
        else ResetReport(
            goal=_pose(reset["goal"]),
            reached=_pose(reset["reached"]),
            covariance=tuple(float(v) for v in reset["covariance"]),
            ok=bool(reset["ok"]),
            detail=str(reset["detail"]),
        ),
        next_start_pose=_pose(b["next_start_pose"]),
        started_ns=int(b["started_ns"]),
        ended_ns=int(b["ended_ns"]),
        wall_time_ns=int(b["wall_time_ns"]),
        timings=tuple(PhaseTiming(str(p), float(d)) for p, d in b["timings"]),
        notes=tuple(str(n) for n in b["notes"]),
        failure=None
        if f is None
        else TrialFailure(kind=f["kind"], reason=str(f["reason"]), policy_version=int(f["policy_version"])),
        bags=tuple(str(p) for p in b.get("bags", ())),  # absent before the flight recorder
        close=_close_from_json(b.get("close")),
        close_plan=_close_plan_from_json(b.get("close_plan")),
        corrections=tuple(  # absent before corrections, and in records never corrected
            RewardCorrection(
                original=None if c["original"] is None else int(c["original"]),
                corrected=int(c["corrected"]),
                wall_time_ns=int(c["wall_time_ns"]),
                source=str(c["source"]),
            )
            for c in b.get("corrections", ())
        ),
    )


def _action_from_json(a: dict[str, Any]) -> SampledAction:
    # Records written while `explore_growth` existed also hold "exploration_scale" (1 unless it was on):
    # not read, since nothing uses a record's log-probabilities but `owmm trials show`.
    return SampledAction(
        types=tuple(PrimitiveType[name] for name in a["types"]),
        grasp_offset=tuple(float(v) for v in a["grasp_offset"]),  # type: ignore[arg-type]
        params=tuple(float(v) for v in a["params"]),
        log_prob_types=float(a["log_prob_types"]),
        log_prob_params=float(a["log_prob_params"]),
        policy_version=int(a["policy_version"]),
    )
