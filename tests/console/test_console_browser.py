"""The console in a real browser (Debian's chromium, headless): the page renders the phase, the trial,
the reward window's banner and countdown, I_s and I_f from the server-sent snapshot, the stop reason
when the run ends, and refuses a request without the token when it listens beyond localhost; driven
over the DevTools protocol (tools/cdp.py), it shows a press as received and uses "correct the
last reward", whose correction is then in the trial record on disk.

chromium's `--dump-dom` writes the DOM once the page's network is idle and the virtual-time budget
is spent; an open event stream keeps the network busy, so each test ends the stream (closes the
console) once the page has fetched what it shows, and nothing here depends on how long anything took.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.console.config import ConsoleConfig
from agent.console.console import Console
from agent.errors import DeviceConnectionError
from agent.trials import TrialStore
from tests.console.fakes import TOKEN, console, play_to_reward_window
from tests.trials.factory import MANIFEST, make_record
from tools.cdp import Chromium

pytestmark = [pytest.mark.browser]

WAIT_S = 60.0  # only so that a browser that hangs fails the test instead of hanging the suite


@pytest.fixture(scope="module")
def chromium() -> str:
    """The browser; a missing one fails the tier (make test installs it), never skips it."""
    path = shutil.which("chromium")
    if path is None:
        pytest.fail("chromium is not installed: apt-get install chromium (make test-host installs it)")
    return path


def _browser(chromium: str, url: str, *, screenshot: Path | None = None) -> subprocess.Popen[str]:
    output = [f"--screenshot={screenshot}", "--window-size=1280,1000"] if screenshot else ["--dump-dom"]
    return subprocess.Popen(
        [chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=2000",
         *output, url],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )  # fmt: skip


def _images_served(c: Console) -> threading.Event:
    """Set once the page has fetched both I_s and I_f."""
    served: set[str] = set()
    both = threading.Event()
    png = c.server.png

    def counting(name: str) -> bytes | None:
        data = png(name)
        served.add(name)
        if {"start", "final"} <= served:
            both.set()
        return data

    c.server.png = counting  # type: ignore[method-assign]
    return both


def _element(dom: str, element_id: str) -> str:
    match = re.search(rf'<[^>]+id="{element_id}"[^>]*>(.*?)</', dom, re.S)
    assert match is not None, f"no element #{element_id} in the page"
    return match.group(1)


@pytest.fixture
def served() -> Iterator[tuple[Console, str]]:
    c = console(ConsoleConfig(bind="0.0.0.0", port=0, token=TOKEN))
    c.open()
    try:
        play_to_reward_window(c.feed)
        yield c, f"http://127.0.0.1:{c.server.address[1]}/"
    finally:
        c.close()


def test_the_page_shows_the_phase_the_window_and_both_images(
    chromium: str, served: tuple[Console, str]
) -> None:
    c, url = served
    both = _images_served(c)
    browser = _browser(chromium, f"{url}?token={TOKEN}")
    try:
        assert both.wait(WAIT_S), "the page never fetched I_s and I_f"
        c.close()  # ends the event stream: the browser then writes its DOM
        dom, _ = browser.communicate(timeout=WAIT_S)
    finally:
        browser.kill()
        browser.wait()
    assert _element(dom, "phase") == "reward"
    assert _element(dom, "trial").startswith("iteration 1 of 2, rollout 1 of 3")
    assert re.search(r'id="banner" class="on"', dom)
    assert "PRESS NOW" in _element(dom, "banner-text")
    assert re.fullmatch(r"\d+ s", _element(dom, "countdown"))
    assert "KEY_PAGEDOWN</b>: opened: reward +1" in dom
    assert re.search(r'id="start"[^>]*data-loaded="7"|data-loaded="7"[^>]*id="start"', dom)
    assert re.search(r'id="final"[^>]*data-loaded="9"|data-loaded="9"[^>]*id="final"', dom)
    assert "target (privileged)" in _element(dom, "start-caption")


def test_the_page_shows_why_the_run_stopped(chromium: str, served: tuple[Console, str]) -> None:
    c, url = served
    both = _images_served(c)
    browser = _browser(chromium, f"{url}?token={TOKEN}")
    try:
        assert both.wait(WAIT_S), "the page never connected"
        c.feed.finished(DeviceConnectionError("base: no 0x211 frame for 0.5 s"))
        c.close()
        dom, _ = browser.communicate(timeout=WAIT_S)
    finally:
        browser.kill()
        browser.wait()
    assert _element(dom, "phase") == "stopped"
    assert "no 0x211 frame" in _element(dom, "stop-reason")
    assert "check the robot" in _element(dom, "stop-advice")


def test_beyond_localhost_the_page_is_refused_without_the_token(
    chromium: str, served: tuple[Console, str]
) -> None:
    _, url = served
    browser = _browser(chromium, url)
    try:
        dom, _ = browser.communicate(timeout=WAIT_S)
    finally:
        browser.kill()
        browser.wait()
    assert "a token is needed" in dom
    assert 'id="phase"' not in dom


def test_correct_the_last_reward_from_the_page_rewrites_the_trial_record(
    chromium: str, served: tuple[Console, str], tmp_path: Path
) -> None:
    c, url = served
    store = TrialStore.create(tmp_path / "run-test", MANIFEST)
    store.write_trial(make_record(0, reward=1))
    c.feed.event(10_000, "reward_answer", {"question": "opened", "value": 1, "source": "button",
                                           "acknowledged": "LED_SCROLLL flashed"})  # fmt: skip
    c.corrections.offer(0, 1)  # what the loop does once trial 1 is committed
    loop = threading.Thread(target=_loop_applies_one_correction, args=(c, store), daemon=True)
    loop.start()
    with Chromium(chromium, timeout_s=WAIT_S) as browser:
        browser.open(f"{url}?token={TOKEN}")
        target = browser.wait_for('document.getElementById("correct-target").textContent.includes("trial 1")'
                                  ' && document.getElementById("correct-target").textContent')  # fmt: skip
        press = browser.evaluate('document.getElementById("press").textContent')
        browser.evaluate(
            'window.confirm = () => true; document.getElementById("correct-reward").value = "0";'
            ' document.getElementById("correct").click(); true'
        )
        shown = browser.wait_for(
            '(document.getElementById("correction").textContent.startsWith("applied")'
            ' && document.getElementById("correct-target").textContent.includes("now 0"))'
            ' && document.getElementById("correction").textContent'
        )
    loop.join(WAIT_S)
    assert target == "would correct trial 1 (reward now +1)"
    assert re.fullmatch(r"press received: \+1 at \d\d:\d\d:\d\d \(LED_SCROLLL flashed\)", press)
    assert shown == "applied: trial 1: reward +1 -> 0 (console)"
    on_disk = json.loads((store.trial_dir(0) / "record.json").read_text())["body"]
    assert on_disk["reward"] == 0
    (correction,) = on_disk["corrections"]
    assert (correction["original"], correction["corrected"], correction["source"]) == (1, 0, "console")
    assert store.load_trial(0).reward == 0  # and the record still verifies


def _loop_applies_one_correction(c: Console, store: TrialStore) -> None:
    """The loop's side: it drains the mailbox at its next drain point."""
    if c.corrections.wait_for_request(WAIT_S):
        c.corrections.drain(store)
