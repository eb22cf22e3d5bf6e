"""Versioned policy checkpoints: one file per version, written atomically, read with weights_only=True.

A file that is truncated, corrupt, of another format or made for a different network is a `DataError`
naming the file and what is wrong; nothing is ever overwritten or silently replaced by another version.

Checksums: every file gets a SHA-256 of all its bytes (weights, optimiser state, sampling stream) in
`<file>.sha256` beside it, in `sha256sum`'s format (so `sha256sum -c` checks it by hand), written
atomically right after the file. It is checked before the file is parsed, and a mismatch is a
`DataError` naming the file. Inside the file (format 2) the weights and the optimiser state carry
digests of their own, which are checked too.

A file without its `.sha256` is loaded with a warning, never refused: a format-1 file was written
before checksums existed (refusing it would strand every run begun before them, and its weights carry
their own digest), and a format-2 file without one is a crash between the file's rename and its
checksum's, whose content the digests inside it still cover, weights and optimiser state alike. A
checkpoint holding NaN or inf anywhere is refused on read and never written.
"""

from __future__ import annotations

import hashlib
import io
import json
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
FORMAT_VERSION = 2  # 2: the optimiser state's digest and the `.sha256` beside the file
_READABLE_FORMATS = (1, 2)
CHECKSUM_SUFFIX = ".sha256"
_NAME = re.compile(r"^policy-v(\d{5})\.pt$")
# Settings that say how the network runs, not what it is: a checkpoint moves freely between them.
_RUNTIME_KEYS = frozenset({"device", "num_threads", "num_interop_threads", "pretrained_encoder_path"})
# Architecture keys added after checkpoints were first written, with the value every older checkpoint
# was made with: a checkpoint without one of them agrees with a config that has that value.
_ADDED_KEYS: Mapping[str, Any] = {"direction_heads": False}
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


def optimizer_digest(state: Mapping[str, Any] | None) -> str | None:
    """SHA-256 over an optimiser `state_dict`: its parameter groups and every state tensor's bytes."""
    if state is None:
        return None
    digest = hashlib.sha256(json.dumps(state.get("param_groups"), sort_keys=True, default=str).encode())
    per_param = state.get("state", {})
    for key in sorted(per_param, key=str):
        for name, value in sorted(per_param[key].items()):
            digest.update(f"{key}|{name}|".encode())
            if isinstance(value, torch.Tensor):
                digest.update(state_digest({str(tuple(value.shape)): value.reshape(-1)}).encode())
            else:
                digest.update(repr(value).encode())
    return digest.hexdigest()


def checksum_path(path: Path) -> Path:
    """Where the SHA-256 of the checkpoint file `path` is kept: `<file>.sha256` beside it."""
    return path.with_name(path.name + CHECKSUM_SUFFIX)


def non_finite_tensors(payload: Mapping[str, Any]) -> list[str]:
    """The names of the floating-point tensors of the weights and the optimiser state that hold a NaN
    or an inf."""
    found = [f"model.{k}" for k, v in payload.get("model", {}).items() if _non_finite(v)]
    optimizer = payload.get("online_optimizer") or {}
    for key, state in optimizer.get("state", {}).items():
        found += [f"online_optimizer.{key}.{name}" for name, v in state.items() if _non_finite(v)]
    return found


def _non_finite(value: object) -> bool:
    return isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(value.isfinite().all())


def _verify_checksum(path: Path, data: bytes) -> bool:
    """True when `path` has a `.sha256` and `data` matches it; False when it has none; `DataError`
    for a mismatch or an unreadable checksum file."""
    sidecar = checksum_path(path)
    try:
        text = sidecar.read_text(encoding="ascii")
    except FileNotFoundError:
        return False
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(f"{sidecar}: unreadable checksum of {path.name}: {err}") from err
    fields = text.split()
    if len(fields) != 2 or fields[1] != path.name or len(fields[0]) != 64:
        raise DataError(f"{sidecar}: not a sha256sum line for {path.name}")
    actual = hashlib.sha256(data).hexdigest()
    if actual != fields[0]:
        raise DataError(
            f"{path}: corrupt policy checkpoint: its sha256 is {actual[:16]}..., {sidecar.name} "
            f"recorded {fields[0][:16]}... when it was written"
        )
    return True


def architecture_mapping(config: PolicyConfig) -> dict[str, Any]:
    """The config keys a checkpoint must agree with (everything but the runtime settings)."""
    return {k: v for k, v in plain_mapping(config).items() if k not in _RUNTIME_KEYS}


def read_checkpoint(path: Path, config: PolicyConfig) -> dict[str, Any]:
    """Load and check one checkpoint file for `config`; tensors land on the CPU."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataError(f"{path}: cannot read policy checkpoint: {err}") from err
    checksummed = _verify_checksum(path, data)  # before a byte of it is parsed
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # damaged bytes raise whatever the unpickler trips on (a KeyError seen)
        raise DataError(f"{path}: corrupt or truncated policy checkpoint ({len(data)} bytes): {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise DataError(f"{path}: not an owmm policy checkpoint (field 'format' is not {FORMAT!r})")
    format_version = payload.get("format_version")
    if format_version not in _READABLE_FORMATS:
        raise DataError(
            f"{path}: checkpoint format_version {format_version!r}, expected one of {_READABLE_FORMATS}"
        )
    if not checksummed:
        why = "written before checksums" if format_version == 1 else "its write was cut off before it"
        log.warning("%s: no %s beside it (%s); loading it on its inner digests", path, CHECKSUM_SUFFIX, why)
    missing = [k for k in _REQUIRED_KEYS if k not in payload]
    if missing:
        raise DataError(f"{path}: checkpoint lacks field(s) {missing}")
    model = payload["model"]
    if not isinstance(model, dict) or payload.get("model_sha256") != state_digest(model):
        raise DataError(f"{path}: corrupt policy checkpoint (the weights do not match their checksum)")
    if format_version >= 2 and payload.get("optimizer_sha256") != optimizer_digest(
        payload["online_optimizer"]
    ):
        raise DataError(
            f"{path}: corrupt policy checkpoint (the optimiser state does not match its checksum)"
        )
    bad = non_finite_tensors(payload)
    if bad:
        raise DataError(f"{path}: holds NaN or inf in {', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''}")
    stored = payload["policy_config"]
    expected = architecture_mapping(config)
    if not isinstance(stored, dict):
        raise DataError(f"{path}: field 'policy_config' is not a table")
    stored = {**_ADDED_KEYS, **stored}
    differing = sorted(k for k in expected.keys() | stored.keys() if stored.get(k) != expected.get(k))
    if differing:
        detail = ", ".join(
            f"{k}: checkpoint {stored.get(k)!r} vs config {expected.get(k)!r}" for k in differing
        )
        raise DataError(f"{path}: checkpoint was made for a different policy config ({detail})")
    return payload


def write_checkpoint(path: Path, payload: dict[str, Any], *, overwrite: bool = False) -> None:
    """Write `payload` atomically (temporary file, fsync, rename), then its `.sha256` the same way.
    Refuses to overwrite an existing file unless `overwrite`, and to write NaN or inf at all."""
    if path.exists() and not overwrite:
        raise DataError(f"{path}: checkpoint already exists; a version is never overwritten")
    bad = non_finite_tensors(payload)
    if bad:
        raise DataError(f"{path}: not written: NaN or inf in {', '.join(bad[:4])}")
    data = checkpoint_bytes(payload)
    atomic_write_bytes(path, data)
    line = f"{hashlib.sha256(data).hexdigest()}  {path.name}\n"
    atomic_write_bytes(checksum_path(path), line.encode("ascii"))
    log.info("wrote policy checkpoint %s", path)


def checkpoint_bytes(payload: Mapping[str, Any]) -> bytes:
    """The file content for `payload`: its format tag, the weights' checksum, and the payload."""
    buffer = io.BytesIO()
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_sha256": state_digest(payload["model"]),
        "optimizer_sha256": optimizer_digest(payload["online_optimizer"]),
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
