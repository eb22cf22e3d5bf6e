"""A run folder's identity, checked before the robot opens: the manifest's object and budget, and the
SHA-256 of the BC checkpoint the run was started from (`origin.json`, beside the manifest).

A resume that names another object, budget, seed or BC checkpoint refuses with `DataError` (exit 2)
and adopts nothing: mixing two runs' trials would make both wrong without a trace. `origin.json` is
written before the run is created; a folder without a manifest is an unfinished creation and gets a
new one. A run from before `origin.json` existed has none, and its checkpoint cannot be checked.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

from agent.errors import DataError
from agent.storage import atomic_write_bytes
from agent.trials.store import RunManifest

log = logging.getLogger(__name__)

ORIGIN_NAME = "origin.json"
_CHUNK = 1 << 20


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def record_origin(run_dir: Path, checkpoint: Path) -> None:
    """Write what a new run starts from (before its manifest, so a half-made folder is made again)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    body = {"bc_checkpoint": str(checkpoint), "bc_checkpoint_sha256": file_sha256(checkpoint)}
    atomic_write_bytes(run_dir / ORIGIN_NAME, (json.dumps(body, indent=2) + "\n").encode())


def require_same_run(
    run_dir: Path,
    manifest: RunManifest,
    *,
    object_id: str,
    iterations: int,
    rollouts_per_iteration: int,
    seed: int,
    checkpoint: Path | None,
) -> None:
    """`DataError` naming every difference between the run in `run_dir` and what a resume asks for."""
    asked = {
        "object_id": object_id,
        "iterations": iterations,
        "rollouts_per_iteration": rollouts_per_iteration,
        "seed": seed,
    }
    differ = [
        f"{key} {getattr(manifest, key)!r}, not {value!r}"
        for key, value in asked.items()
        if getattr(manifest, key) != value
    ]
    if checkpoint is not None:
        recorded = _recorded_sha256(run_dir)
        if recorded is None:
            log.warning("%s has no %s: its BC checkpoint cannot be checked", run_dir, ORIGIN_NAME)
        elif recorded != file_sha256(checkpoint):
            differ.append(f"BC checkpoint sha256 {recorded[:12]}..., not that of {checkpoint}")
    if differ:
        raise DataError(
            f"{run_dir} holds another run ({'; '.join(differ)}): resume it with its own settings, "
            "or choose another --run-dir"
        )


def _recorded_sha256(run_dir: Path) -> str | None:
    path = run_dir / ORIGIN_NAME
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_bytes())["bc_checkpoint_sha256"]
    except (ValueError, KeyError, TypeError) as err:
        raise DataError(f"{path}: malformed: {err}") from err
    if not isinstance(value, str):
        raise DataError(f"{path}: bc_checkpoint_sha256 is not a string")
    return value
