"""The base's 50 Hz command stream (0x111) while the operator console serves 0, 1 and 4 pages, on
python-can's virtual bus (the thread stream, the Ranger emulator in the process).

The console is wired as on the robot: its feed is the base's tap (every CAN frame), a loop stand-in
changes the phase at 10 Hz and gives a new I_s and I_f (640 x 480) twice a second, and each client
reads the server-sent events as the page does and fetches every new image, so the server's threads
encode PNGs and JSON beside the stream. Figures only; `python -m benchmarks bench_console_clients`.
"""

from __future__ import annotations

import http.client
import json
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import numpy as np
import numpy.typing as npt

from agent.base.ranger_driver import RangerBase, RangerConfig
from agent.camera.interface import CameraIntrinsics, RGBDFrame
from agent.console.config import ConsoleConfig
from agent.console.feed import ConsoleFeed
from agent.console.server import ConsoleServer
from agent.console.state import ConsoleState, RunInfo
from agent.taps import TapHub
from benchmarks.bench_stream_load import SECONDS, _jitter_line, _measure
from firmware_shims.ranger.emulator import EmulatorConfig, RangerEmulator

CLIENTS = (0, 1, 4)
CHANNEL = "bench-console"


def _images(count: int = 4) -> list[npt.NDArray[np.uint8]]:
    """Camera-sized images made before the clock runs: the camera driver's cost is not the console's."""
    rng = np.random.default_rng(0)
    ramp = np.linspace(0, 200, 640, dtype=np.float32)[None, :, None]
    return [(ramp + rng.integers(0, 40, (480, 640, 3))).astype(np.uint8) for _ in range(count)]


def _frame(seq: int, rgb: npt.NDArray[np.uint8], depth: npt.NDArray[np.float32]) -> RGBDFrame:
    intrinsics = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=320.0, cy=240.0)
    return RGBDFrame(seq * 1_000_000, seq, rgb, depth, intrinsics)


@contextmanager
def _run_feed(feed: ConsoleFeed) -> Iterator[None]:
    """The loop's side: a phase every 0.1 s, a new I_s and I_f every 0.5 s."""
    stop = threading.Event()
    images = _images()
    depth = np.ones((480, 640), dtype=np.float32)
    target = {"p_base": (1.0, 0.0, 1.0), "n_base": (-1.0, 0.0, 0.0), "source": "bench"}

    def loop() -> None:
        seq = 0
        while not stop.wait(0.1):
            seq += 1
            feed.phase("execute" if seq % 2 else "reward", seq // 10, 0)
            if seq % 5 == 0:
                for kind in ("grasp_target", "final_frame"):
                    n = seq * 2 + (kind == "final_frame")
                    frame = _frame(n, images[n % len(images)], depth)
                    feed.camera_frame(frame)
                    feed.event(frame.stamp_ns, kind, {"frame_seq": frame.seq, **target})

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


@contextmanager
def _clients(port: int, n: int, counts: dict[str, int]) -> Iterator[None]:
    """`n` pages: each reads the event stream and fetches each new image, as page.html does."""
    stop = threading.Event()

    def page() -> None:
        stream = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        images = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        stream.request("GET", "/events")
        response = stream.getresponse()
        shown: dict[str, int] = {}
        while not stop.is_set():
            line = response.readline()
            if not line:
                break
            if not line.startswith(b"data: "):
                continue
            counts["snapshots"] += 1
            body = json.loads(line.removeprefix(b"data: "))
            for name in ("start", "final"):
                shot = body[name]
                if shot is not None and shot["seq"] != shown.get(name):
                    shown[name] = shot["seq"]
                    images.request("GET", shot["url"])
                    images.getresponse().read()
                    counts["images"] += 1
        stream.close()
        images.close()

    threads = [threading.Thread(target=page, daemon=True) for _ in range(n)]
    for thread in threads:
        thread.start()
    try:
        yield
    finally:
        stop.set()
        for thread in threads:
            thread.join(15)


def main() -> None:
    print(f"{SECONDS:.0f} s each; virtual bus, thread stream; the console serving N pages (SSE + images)")
    info = RunInfo(object_id="bench", iterations=1, rollouts_per_iteration=10, reward_kind="button",
                   window_s=30.0, press_meaning=())  # fmt: skip
    for n in CLIENTS:
        state = ConsoleState(info)
        feed = ConsoleFeed(state)
        server = ConsoleServer(ConsoleConfig(port=0), state)
        emulator = RangerEmulator(
            lambda: can.Bus(interface="virtual", channel=CHANNEL), config=EmulatorConfig()
        )
        with emulator, RangerBase(RangerConfig(interface="virtual", channel=CHANNEL)) as base, server:
            hub = TapHub(
                base.clock
            )  # as Robot.attach_tap wires it: every frame of the base reaches the console
            hub.add(feed)
            base.tap = hub
            counts = {"snapshots": 0, "images": 0}
            sniffer = can.Bus(interface="virtual", channel=CHANNEL)
            try:
                with _run_feed(feed), _clients(server.address[1], n, counts):
                    time.sleep(0.5)  # the pages connect
                    counts.update(snapshots=0, images=0)
                    stamps = _measure(base, sniffer)
                    served = dict(counts) if n else {}
            finally:
                sniffer.shutdown()
        label = f"console, {n} client{'' if n == 1 else 's'}:"
        print(
            _jitter_line(label, stamps, base._period, {f"{k} served": v for k, v in served.items()}),
            flush=True,
        )


if __name__ == "__main__":
    main()
