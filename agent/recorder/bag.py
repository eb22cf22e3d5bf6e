"""One bag on disk: a rosbags rosbag2 `Writer` in MCAP storage whose chunks are small and flushed, and
which rotates to a new split past a size bound.

rosbags closes an MCAP chunk at a fixed 1 MiB and leaves it in Python's file buffer; a `kill -9` then
loses everything since the last large write. `_FlushedMcapWriter` closes chunks at our size or age and
flushes each one to the kernel, so a crash leaves a file that MCAP readers read up to the last chunk
(only the summary at the end, and `metadata.yaml`, are missing). It relies on `McapWriter`'s
`chunk`/`close_chunk`/`bio`, which is why rosbags is pinned to a minor release in pyproject.toml.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter

from agent.errors import AgentError
from agent.lifecycle import Lifecycle
from agent.recorder.messages import typestore


class RecorderError(AgentError):
    """The recorder cannot write (disk full, a bag folder exists, a message does not serialise)."""


class _FlushedMcapWriter(McapWriter):
    chunk_bytes = 1 << 20  # replaced per bag by `_writer_class`
    max_chunk_age_s = 1.0

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self._chunk_opened = time.monotonic()

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        super().write(connection, timestamp, data)
        pending = self.chunk.bio.tell()
        if pending and (
            pending >= self.chunk_bytes or time.monotonic() - self._chunk_opened >= self.max_chunk_age_s
        ):
            self.close_chunk()

    def close_chunk(self) -> None:
        super().close_chunk()
        self.bio.flush()  # into the kernel: a killed process loses nothing written so far
        self._chunk_opened = time.monotonic()

    def pending_age_s(self) -> float:
        return time.monotonic() - self._chunk_opened if self.chunk.bio.tell() else 0.0


def _writer_class(chunk_bytes: int, max_chunk_age_s: float) -> type[Writer]:
    storage = type(
        "_Storage", (_FlushedMcapWriter,), {"chunk_bytes": chunk_bytes, "max_chunk_age_s": max_chunk_age_s}
    )

    class _Writer(Writer):
        STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: storage}  # noqa: RUF012

    return _Writer


class RotatingBag(Lifecycle):
    """A bag folder `<path>`, continued in `<path>.1`, `<path>.2`... once a file passes `max_bag_bytes`.

    Connections are added per split on first use of a topic; `paths` lists every split so far.
    Not thread-safe: the recorder's writer thread is its only user.
    """

    def __init__(
        self,
        path: Path,
        *,
        max_bag_bytes: int,
        chunk_bytes: int,
        max_chunk_age_s: float,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        self.path = path
        self.max_bag_bytes = max_bag_bytes
        self._writer_cls = _writer_class(chunk_bytes, max_chunk_age_s)
        self.custom_data = dict(custom_data or {})
        self.paths: list[Path] = []
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        self.messages = 0

    def _open(self) -> None:
        self._start_split()

    def _start_split(self) -> None:
        path = self.path if not self.paths else self.path.with_name(f"{self.path.name}.{len(self.paths)}")
        writer = self._writer_cls(path, version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in self.custom_data.items():
            writer.set_custom_data(key, value)
        try:
            writer.open()
        except Exception as err:
            raise RecorderError(f"cannot open bag {path}: {err}") from err
        self._writer = writer
        self._connections = {}
        self.paths.append(path)

    def write(self, topic: str, msgtype: str, stamp_ns: int, message: Any) -> None:
        self._require_open()
        writer = self._writer
        assert writer is not None
        if self._file_bytes() >= self.max_bag_bytes:
            self._finish_split()
            self._start_split()
            writer = self._writer
            assert writer is not None
        connection = self._connections.get(topic)
        if connection is None:
            connection = writer.add_connection(topic, msgtype, typestore=typestore())
            self._connections[topic] = connection
        writer.write(connection, stamp_ns, typestore().serialize_cdr(message, msgtype))
        self.messages += 1

    def flush(self) -> None:
        """Write out the pending chunk now (a sync point: everything written so far survives a crash)."""
        storage = self._storage()
        if storage is not None and storage.chunk.bio.tell():
            storage.close_chunk()

    def flush_if_old(self, max_age_s: float) -> None:
        storage = self._storage()
        if storage is not None and storage.pending_age_s() >= max_age_s:
            storage.close_chunk()

    def _storage(self) -> _FlushedMcapWriter | None:
        storage = self._writer.storage if self._writer is not None else None
        return storage if isinstance(storage, _FlushedMcapWriter) else None

    def _file_bytes(self) -> int:
        storage = self._storage()
        return 0 if storage is None else storage.bio.tell()

    def _finish_split(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()

    def _close(self) -> None:
        self._finish_split()

    def total_bytes(self) -> int:
        return sum(f.stat().st_size for p in self.paths if p.exists() for f in p.iterdir() if f.is_file())
