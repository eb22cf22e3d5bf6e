"""A kill -9 mid-recording leaves a bag that the independent `mcap` reader opens, with everything
written before the kill's sync point."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

from agent.recorder import messages as mm
from tests.recorder.crash_writer import sample

pytestmark = pytest.mark.unit

N = 500


def test_a_bag_killed_mid_recording_reads_up_to_the_kill(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.recorder.crash_writer", str(tmp_path), str(N)],
        cwd=root,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == f"flushed {N}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    bag = tmp_path / "bags" / "crash-trial-000000"
    assert not (bag / "metadata.yaml").exists()  # written only by a clean close: this was a crash
    store = mm.typestore()
    messages = _read_to_the_torn_tail(bag / f"{bag.name}.mcap")
    currents = [store.deserialize_cdr(d, name) for topic, name, d in messages if topic == "/arm/joint_states"]
    ticks = [store.deserialize_cdr(d, name) for topic, name, d in messages if topic == "/owmm/events"]
    assert len(currents) >= N  # the flushed ones, and maybe some written after
    for k, msg in enumerate(currents):
        assert (mm.stamp_ns_of(msg.header), tuple(msg.effort)) == (sample(k).stamp_ns, sample(k).amps)
    assert [t.json for t in ticks if t.kind == "tick"] == [f'{{"k": {k}}}' for k in range(N)]


def _read_to_the_torn_tail(path: Path) -> list[tuple[str, str, bytes]]:
    """(topic, schema, data) of every message the `mcap` reader reads before the end of the file.

    A crashed file has no footer and no summary, so the reader must go through it in order (mcap's
    `NonSeekingReader`, what its `make_reader` picks for a stream without an index), and the kill may
    have torn the last record in half: the reader's error there ends the file."""
    messages: list[tuple[str, str, bytes]] = []
    with path.open("rb") as f:
        try:
            for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                assert schema is not None
                messages.append((channel.topic, schema.name, message.data))
        except McapError:
            pass  # the torn tail; every complete chunk before it has been read
    return messages
