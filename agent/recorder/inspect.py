"""What a recorded bag holds, for `owmm trials show`: its topics, types and message counts."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from rosbags.rosbag2 import Reader

from agent.errors import DataError


class TopicCount(NamedTuple):
    topic: str
    msgtype: str
    messages: int


def bag_topics(path: Path) -> list[TopicCount]:
    """From the bag's metadata.yaml; `DataError` when the folder is gone or was never closed."""
    if not path.is_dir():
        raise DataError(f"{path}: no such bag (deleted by the recorder's size budget?)")
    if not (path / "metadata.yaml").is_file():
        raise DataError(f"{path}: no metadata.yaml (not closed cleanly); open its .mcap with an MCAP reader")
    try:
        with Reader(path) as reader:
            return sorted(TopicCount(c.topic, c.msgtype, c.msgcount) for c in reader.connections)
    except Exception as err:
        raise DataError(f"{path}: unreadable bag: {err}") from err
