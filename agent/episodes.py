"""The demonstration format `{I_s, g, C_1..N, c_1..N}` with metadata, one `.npz` file per episode.

The harness's scripted expert writes it, teleoperated demonstrations on the robot will write it, and
behaviour cloning reads it. Actions are stored in the policy's normalised space: every component of
`grasp_offset` and `params` lies in [-1, 1] (the primitives scale them to metres and m/s).
A record that does not validate is a `DataError` naming the file and the field.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.errors import DataError
from agent.storage import atomic_write_bytes
from agent.types import PrimitiveType

FORMAT_VERSION = 1
SUFFIX = ".episode.npz"


@dataclass(frozen=True, kw_only=True)
class Episode:
    """One demonstration.

    `image_rgb` is I_s as H x W x 3 uint8; `image_depth_m` the aligned depth (H x W float32, 0 = none),
    or None for RGB-only sources. `types` are the primitive types C_1..N and `params` their
    continuous parameters c_1..N, one per type.
    """

    image_rgb: npt.NDArray[np.uint8]
    image_depth_m: npt.NDArray[np.float32] | None
    grasp_offset: tuple[float, float, float]
    types: tuple[PrimitiveType, ...]
    params: tuple[float, ...]
    object_id: str
    source: str  # "sim-expert", "teleop", ...
    stamp_ns: int  # wall-clock time the episode was recorded (ns since the epoch)
    success: bool | None = None
    extra: tuple[tuple[str, str], ...] = ()
    operator: str = ""
    calibration: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        _validate(self, where="episode")


def _validate(ep: Episode, *, where: str) -> None:
    def bad(field: str, why: str) -> DataError:
        return DataError(f"{where}: field {field!r} {why}")

    rgb = ep.image_rgb
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise bad("image_rgb", f"must be an H x W x 3 uint8 array, got {_describe(rgb)}")
    if ep.image_depth_m is not None:
        d = ep.image_depth_m
        if not isinstance(d, np.ndarray) or d.dtype != np.float32 or d.shape != rgb.shape[:2]:
            raise bad("image_depth_m", f"must be a {rgb.shape[:2]} float32 array, got {_describe(d)}")
    if len(ep.grasp_offset) != 3 or not all(_unit(v) for v in ep.grasp_offset):
        raise bad("grasp_offset", f"must be 3 numbers in [-1, 1], got {ep.grasp_offset!r}")
    if not ep.types:
        raise bad("types", "must name at least one primitive")
    if not all(isinstance(t, PrimitiveType) for t in ep.types):
        raise bad("types", f"must be PrimitiveType values, got {ep.types!r}")
    if len(ep.params) != len(ep.types) or not all(_unit(v) for v in ep.params):
        raise bad("params", f"must be {len(ep.types)} numbers in [-1, 1], got {ep.params!r}")
    if not ep.object_id or not ep.source:
        raise bad("object_id/source", "must not be empty")


def _unit(v: object) -> bool:
    return isinstance(v, float | int) and math.isfinite(v) and -1.0 <= v <= 1.0


def _describe(a: object) -> str:
    if isinstance(a, np.ndarray):
        return f"{a.dtype} array of shape {a.shape}"
    return type(a).__name__


def save_episode(path: Path, episode: Episode) -> Path:
    """Write `episode` atomically to `path` (the suffix `.episode.npz` is added if missing)."""
    if not path.name.endswith(SUFFIX):
        path = path.with_name(path.name + SUFFIX)
    meta = {
        "format_version": FORMAT_VERSION,
        "grasp_offset": list(episode.grasp_offset),
        "types": [t.name for t in episode.types],
        "params": list(episode.params),
        "object_id": episode.object_id,
        "source": episode.source,
        "stamp_ns": episode.stamp_ns,
        "success": episode.success,
        "extra": dict(episode.extra),
        "operator": episode.operator,
        "calibration": dict(episode.calibration),
    }
    arrays: dict[str, Any] = {
        "image_rgb": episode.image_rgb,
        "meta": np.frombuffer(json.dumps(meta).encode(), np.uint8),
    }
    if episode.image_depth_m is not None:
        arrays["image_depth_m"] = episode.image_depth_m
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_episode(path: Path) -> Episode:
    """Read and validate one episode; any problem is a `DataError` naming the file."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "image_rgb" not in data or "meta" not in data:
                raise DataError(f"{path}: not an episode file (missing image_rgb or meta)")
            meta = json.loads(bytes(data["meta"]).decode())
            rgb = data["image_rgb"]
            depth = data.get("image_depth_m", None)
    except DataError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:  # truncated, bad JSON
        raise DataError(f"{path}: unreadable episode file: {err}") from err
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        raise DataError(f"{path}: field 'format_version' must be {FORMAT_VERSION}")
    try:
        types = tuple(PrimitiveType[name] for name in meta["types"])
        return Episode(
            image_rgb=rgb,
            image_depth_m=depth,
            grasp_offset=tuple(float(v) for v in meta["grasp_offset"]),  # type: ignore[arg-type]
            types=types,
            params=tuple(float(v) for v in meta["params"]),
            object_id=str(meta["object_id"]),
            source=str(meta["source"]),
            stamp_ns=int(meta["stamp_ns"]),
            success=meta.get("success"),
            extra=_pairs(meta.get("extra", {})),
            operator=str(meta.get("operator", "")),
            calibration=_pairs(meta.get("calibration", {})),
        )
    except DataError as err:
        raise DataError(f"{path}: {err}") from err
    except (KeyError, TypeError, ValueError) as err:
        raise DataError(f"{path}: field {err} is missing or malformed") from err


def _pairs(value: object) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((str(k), str(v)) for k, v in dict(value).items()))  # type: ignore[call-overload]


def iter_episodes(folder: Path) -> Iterator[Path]:
    """Episode files in `folder`, in name order."""
    if not folder.is_dir():
        raise DataError(f"{folder}: episode folder does not exist")
    yield from sorted(folder.glob(f"*{SUFFIX}"))


def load_episodes(folder: Path) -> list[Episode]:
    return [load_episode(p) for p in iter_episodes(folder)]
