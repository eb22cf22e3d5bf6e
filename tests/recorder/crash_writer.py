"""Run by the kill -9 test in a subprocess: records `N` joint-current samples and events into a bag
with small chunks, waits until they are in the file, says so on stdout, then goes on writing until
it is killed. `python -m tests.recorder.crash_writer RUN_DIR N`"""

from __future__ import annotations

import sys
from pathlib import Path

from agent.recorder.config import RecorderConfig
from agent.recorder.recorder import FlightRecorder
from agent.safety import JointCurrents


def sample(k: int) -> JointCurrents:
    return JointCurrents(1_000_000 * (k + 1), tuple(0.01 * k + j for j in range(6)))


def main() -> None:
    run_dir, n = Path(sys.argv[1]), int(sys.argv[2])
    # An hour-long chunk age: only the chunk size and the explicit flush write chunks out.
    config = RecorderConfig(record="on", chunk_bytes=4096, max_chunk_age_s=3600.0)
    recorder = FlightRecorder(config).open()
    recorder.trial_started(run_dir=run_dir, run_id="crash", trial_index=0, stamp_ns=0)
    for k in range(n):
        recorder.joint_currents(sample(k))
        recorder.event(sample(k).stamp_ns, "tick", {"k": k})
    if not recorder.flush():
        sys.exit("flush timed out")
    print(f"flushed {n}", flush=True)
    k = n
    while True:  # until killed: more samples, some of them in a chunk never written out
        recorder.joint_currents(sample(k))
        k += 1
        if k % 1000 == 0:
            recorder.flush()


if __name__ == "__main__":
    main()
