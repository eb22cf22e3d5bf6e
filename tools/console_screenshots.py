"""The console's two screenshots in docs/console/, from a real `owmm adapt` on the simulated robot.

A tiny policy (BC on synthetic demos, 32 px images) runs 1 iteration x 3 rollouts on D1 with the
terminal reward (it waits for the operator, as the button does) and the console on. One headless
chromium page stays connected through the run: it is shot during the first reward window the terminal
asks in (reward-window.png); the tool then answers +1 at the terminal, corrects that trial's reward
from the page's control once it is committed (to 0, to show the control at work), and stops the robot
from the page in the next trial; once the agent has exited (143), the page, which keeps the last
state, is shot again (stopped.png). A trial with a safety trip gets -1 without a window; the seed
picks the policy's draws, and the default one gives a window in trial 2 and a third trial to stop in.

    PYTHONPATH=. .venv/bin/python -m tools.console_screenshots [--out docs/console]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.config import load_config
from agent.episodes import Episode, load_episodes, save_episode
from agent.policy.trainer import PolicyTrainer
from agent.types import PrimitiveType
from tools.cdp import Chromium
from tools.console_client import events, free_port, post_control

REPO = Path(__file__).resolve().parents[1]
TOKEN = "screenshot-token-0123456789"
WAIT_S = 600.0
TINY = """
[policy]
image_size_px = 32
encoder_channels = [8, 16]
encoder_pool_cells = 2
feature_dim = 16
hidden_dim = 16

[trainer]
bc_max_epochs = 3
bc_patience_epochs = 2
online_gradient_steps = 2

[adapt]
seed = {seed}

[console]
enabled = true
bind = "127.0.0.1"
port = {port}
token = "{token}"
"""


def _tiny_policy(root: Path, port: int, seed: int) -> tuple[Path, Path, Path]:
    """(config, demos, BC checkpoint): synthetic demos of a pull, trained for a few epochs."""
    config_path = root / "tiny.toml"
    config_path.write_text(TINY.format(port=port, token=TOKEN, seed=seed))
    config = load_config(config_path)
    demos = root / "demos"
    rng = np.random.default_rng(0)
    for k in range(6):
        episode = Episode(
            image_rgb=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
            image_depth_m=rng.uniform(0.5, 2.0, (32, 32)).astype(np.float32),
            grasp_offset=(0.0, 0.0, 0.0),
            types=(PrimitiveType.OPEN, PrimitiveType.OPEN),
            params=(-0.6, -0.6),
            object_id="synthetic",
            source="screenshot",
            stamp_ns=time.time_ns(),
            success=True,
        )
        save_episode(demos / f"demo-{k}", episode)
    trainer = PolicyTrainer(config.policy, config.trainer, root / "bc")
    return config_path, demos, trainer.train_bc(load_episodes(demos)).checkpoint


def _prompted(log: Path) -> list[int]:
    """The trials (0-based) the terminal reward has asked about so far."""
    return [int(m) for m in re.findall(r"reward for trial (\d+) \(", log.read_text(errors="replace"))]


def _wait_listening(port: int, child: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if child.poll() is not None:
            raise RuntimeError(f"owmm adapt exited {child.returncode} before the console listened")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return
        except OSError:
            time.sleep(0.2)
    raise TimeoutError("the console never listened")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "console")
    parser.add_argument("--seed", type=int, default=2, help="[adapt] seed (the policy's draws)")
    parser.add_argument("--object", default="D1")
    parser.add_argument("--rollouts", type=int, default=3)
    parser.add_argument("--keep", action="store_true", help="keep the run folder (printed)")
    args = parser.parse_args(argv)
    chromium = shutil.which("chromium")
    if chromium is None:
        print("chromium is not installed (apt-get install chromium)", file=sys.stderr)
        return 1
    root = Path(tempfile.mkdtemp(prefix="owmm-screenshots-"))
    port = free_port()
    config, demos, checkpoint = _tiny_policy(root, port, args.seed)
    base = f"http://127.0.0.1:{port}"
    log = root / "agent.log"
    child = subprocess.Popen(
        [sys.executable, "-m", "agent", "--config", str(config), "adapt", "--object", args.object,
         "--iterations", "1", "--rollouts", str(args.rollouts), "--checkpoint", str(checkpoint),
         "--demos", str(demos), "--run-dir", str(root / "run"), "--reward", "terminal"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log.open("wb"),
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    assert child.stdin is not None
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        _wait_listening(port, child)
        with Chromium(chromium, timeout_s=WAIT_S) as page:
            page.open(f"{base}/?token={TOKEN}")
            step, answered = "window 1", -1
            for state in events(f"{base}/events?token={TOKEN}", timeout_s=WAIT_S):
                # A trial with a safety trip has its -1 without asking: a window is real once the
                # terminal has prompted for it.
                prompted = _prompted(log)
                if step == "window 1" and prompted and state["final"] is not None:
                    answered = prompted[-1]
                    seq = state["final"]["seq"]
                    page.wait_for(f'document.getElementById("final").dataset.loaded === "{seq}"'
                                  ' && document.getElementById("banner").className === "on"')  # fmt: skip
                    (args.out / "reward-window.png").write_bytes(page.screenshot())
                    child.stdin.write(b"1\n")  # the operator: opened
                    child.stdin.flush()
                    step = "committed"
                elif step == "committed" and (state["correction"]["open"] or {}).get("trial") == answered + 1:
                    fix = {"trial": answered + 1, "reward": 0}
                    print(*post_control(f"{base}/correct?token={TOKEN}", "correct", fix, timeout_s=WAIT_S))
                    # then the operator stops the robot in the next trial (a run whose last trial was
                    # the answered one ends done instead: choose --seed and --rollouts so it is not)
                    print(*post_control(f"{base}/stop?token={TOKEN}", "stop", timeout_s=WAIT_S))
                    step = "stopping"
            code = child.wait(WAIT_S)
            page.wait_for(
                'document.getElementById("stopped").className === "on" && document.getElementById("conn")'
                '.textContent.startsWith("agent not reachable")'
            )
            (args.out / "stopped.png").write_bytes(page.screenshot())
        print(f"owmm adapt exited {code} ({step}); screenshots in {args.out}; the run in {root}")
        return 0 if step == "stopping" else 1
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
