"""Durable writes and the demonstration format: a bad record is rejected with a message naming it."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agent.episodes import Episode, load_episode, load_episodes, save_episode
from agent.errors import DataError
from agent.storage import atomic_write_bytes, atomic_writer, name_part
from agent.types import PrimitiveType

pytestmark = pytest.mark.unit


def _episode(**overrides: object) -> Episode:
    fields: dict[str, object] = {
        "image_rgb": np.zeros((8, 6, 3), np.uint8),
        "image_depth_m": np.ones((8, 6), np.float32),
        "grasp_offset": (0.1, -0.2, 0.0),
        "types": (PrimitiveType.UNLOCK, PrimitiveType.OPEN),
        "params": (-0.5, 1.0),
        "object_id": "A1",
        "source": "sim-expert",
        "stamp_ns": 123,
        "success": True,
    }
    fields.update(overrides)
    return Episode(**fields)  # type: ignore[arg-type]


def test_atomic_write_leaves_no_temporary_files(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "record.bin"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in target.parent.iterdir()) == ["record.bin"]


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path: Path) -> None:
    target = tmp_path / "record.bin"
    atomic_write_bytes(target, b"old")

    class WriteFailedError(Exception):
        pass

    def write_half() -> None:
        with atomic_writer(target) as f:
            f.write(b"half")
            raise WriteFailedError

    with pytest.raises(WriteFailedError):
        write_half()
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["record.bin"]


def test_episode_round_trip(tmp_path: Path) -> None:
    path = save_episode(tmp_path / "ep0", _episode())
    assert path.name == "ep0.episode.npz"
    loaded = load_episode(path)
    assert loaded.types == (PrimitiveType.UNLOCK, PrimitiveType.OPEN)
    assert loaded.params == (-0.5, 1.0)
    assert loaded.grasp_offset == pytest.approx((0.1, -0.2, 0.0))
    assert loaded.image_depth_m is not None
    np.testing.assert_array_equal(loaded.image_rgb, np.zeros((8, 6, 3), np.uint8))
    assert [e.object_id for e in load_episodes(tmp_path)] == ["A1"]


def test_episode_rejects_out_of_range_parameter() -> None:
    with pytest.raises(DataError, match=r"field 'params'"):
        _episode(params=(-0.5, 1.5))


def test_episode_rejects_wrong_image_type() -> None:
    with pytest.raises(DataError, match=r"field 'image_rgb'"):
        _episode(image_rgb=np.zeros((8, 6), np.float32))


def test_truncated_episode_file_names_the_file(tmp_path: Path) -> None:
    path = save_episode(tmp_path / "ep0", _episode())
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(DataError, match=r"ep0\.episode\.npz: unreadable"):
        load_episode(path)


def test_episode_with_unknown_primitive_is_rejected(tmp_path: Path) -> None:
    path = save_episode(tmp_path / "ep0", _episode())
    with zipfile.ZipFile(path) as z:
        rgb = z.read("image_rgb.npy")
    bad_meta = b'{"format_version": 1, "types": ["JUMP"], "params": [0.0], "grasp_offset": [0, 0, 0]}'
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("image_rgb.npy", rgb)
        meta = np.frombuffer(bad_meta, np.uint8)
        buf = io.BytesIO()
        np.save(buf, meta)
        z.writestr("meta.npy", buf.getvalue())
    with pytest.raises(DataError, match=r"ep0\.episode\.npz: field 'JUMP'"):
        load_episode(path)


def test_name_part_makes_a_partnet_name_one_path_component() -> None:
    assert name_part("partnet:/data/Fridge/12248:link_0") == "partnet_data_Fridge_12248_link_0"
    assert name_part("train-C1") == "train-C1"
