"""Versioned policy checkpoints: one file per version, written atomically, read with weights_only=True.

A file that is truncated, corrupt, of another format or made for a different network is a `DataError`
naming the file and what is wrong; nothing is ever overwritten or silently replaced by another version.
"""

from __future__ import annotations

import hashlib
import io
import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from agent.errors import DataError
from agent.policy.config import PolicyConfig, plain_mapping
from agent.storage import atomic_write_bytes

log = logging.getLogger(__name__)

FORMAT = "owmm-policy"
FORMAT_VERSION = 1
_NAME = re.compile(r"^policy-v(\d{5})\.pt$")
# Settings that say how the network runs, not what it is: a checkpoint moves freely between them.
_RUNTIME_KEYS = frozenset({"device", "num_threads", "num_interop_threads", "pretrained_encoder_path"})
_REQUIRED_KEYS = ("version", "kind", "policy_config", "model", "online_optimizer", "sampling_rng")


def state_digest(state: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes: torch.load does not check the zip's
    CRCs, so a flipped bit in the weights would otherwise load silently."""
    digest = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def architecture_mapping(config: PolicyConfig) -> dict[str, Any]:
    """The config keys a checkpoint must agree with (everything but the runtime settings)."""
    return {k: v for k, v in plain_mapping(config).items() if k not in _RUNTIME_KEYS}


def read_checkpoint(path: Path, config: PolicyConfig) -> dict[str, Any]:
    """Load and check one checkpoint file for `config`; tensors land on the CPU."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataError(f"{path}: cannot read policy checkpoint: {err}") from err
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # damaged bytes raise whatever the unpickler trips on (a KeyError seen)
        raise DataError(f"{path}: corrupt or truncated policy checkpoint ({len(data)} bytes): {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DataError(f"{path}: not an owmm policy checkpoint (field 'format' is not {FORMAT!r})")
    if payload.get("format_version") != FORMAT_VERSION:
        raise DataError(
            f"{path}: checkpoint format_version {payload.get('format_version')!r}, expected {FORMAT_VERSION}"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in payload]
    if missing:
        raise DataError(f"{path}: checkpoint lacks field(s) {missing}")
    model = payload["model"]
    if not isinstance(model, dict) or payload.get("model_sha256") != state_digest(model):
        raise DataError(f"{path}: corrupt policy checkpoint (the weights do not match their checksum)")
    stored = payload["policy_config"]
    expected = architecture_mapping(config)
    if not isinstance(stored, dict):
        raise DataError(f"{path}: field 'policy_config' is not a table")
    differing = sorted(k for k in expected.keys() | stored.keys() if stored.get(k) != expected.get(k))
    if differing:
        detail = ", ".join(
            f"{k}: checkpoint {stored.get(k)!r} vs config {expected.get(k)!r}" for k in differing
        )
        raise DataError(f"{path}: checkpoint was made for a different policy config ({detail})")
    return payload


def write_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write `payload` atomically (temporary file, fsync, rename); refuses to overwrite an existing file."""
    if path.exists():
        raise DataError(f"{path}: checkpoint already exists; a version is never overwritten")
    atomic_write_bytes(path, checkpoint_bytes(payload))
    log.info("wrote policy checkpoint %s", path)


def checkpoint_bytes(payload: Mapping[str, Any]) -> bytes:
    """The file content for `payload`: its format tag, the weights' checksum, and the payload."""
    buffer = io.BytesIO()
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_sha256": state_digest(payload["model"]),
    }
    torch.save({**payload, **header}, buffer)
    return buffer.getvalue()


class CheckpointStore:
    """The folder of one run's checkpoints: `policy-v00000.pt` (BC), `policy-v00001.pt`, ..."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def path(self, version: int) -> Path:
        return self.folder / f"policy-v{version:05d}.pt"

    def versions(self) -> list[int]:
        if not self.folder.is_dir():
            return []
        found = (_NAME.match(p.name) for p in self.folder.iterdir())
        return sorted(int(m.group(1)) for m in found if m)

    def latest_version(self) -> int | None:
        versions = self.versions()
        return versions[-1] if versions else None

    def read(self, version: int, config: PolicyConfig) -> dict[str, Any]:
        path = self.path(version)
        payload = read_checkpoint(path, config)
        if payload["version"] != version:
            raise DataError(f"{path}: file name says version {version}, content says {payload['version']!r}")
        return payload

    def write(self, payload: dict[str, Any]) -> Path:
        path = self.path(int(payload["version"]))
        write_checkpoint(path, payload)
        return path
