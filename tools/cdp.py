"""Headless chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`: fd 3 in,
fd 4 out, NUL-separated JSON), so a test can click the page's controls without a WebDriver or a
websocket package. Only what the console's browser tier and screenshots use: open a page, evaluate
JavaScript, await a condition (a MutationObserver in the page, not a poll), take a screenshot."""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import os
import select
import signal
import subprocess
import tempfile
import time
from types import TracebackType
from typing import Any

# Resolves with the expression's value once it is truthy, re-checked on every change to the DOM.
_AWAIT = """new Promise((resolve) => {
  const check = () => {
    let v = null;
    try { v = (%s); } catch (_) { v = null; }
    if (v) { resolve(v); return true; }
    return false;
  };
  if (!check()) {
    const seen = new MutationObserver(() => { if (check()) { seen.disconnect(); } });
    const all = {subtree: true, childList: true, characterData: true, attributes: true};
    seen.observe(document.documentElement, all);
  }
})"""


def _above(fd: int, lowest: int = 20) -> int:
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD, lowest)
    os.close(fd)
    return moved


class CdpError(RuntimeError):
    """The browser answered a command with an error, or went away, or did not answer in time."""


class Chromium:
    """One headless chromium with one page; a context manager that kills it on exit."""

    def __init__(self, chromium: str, *, timeout_s: float = 60.0) -> None:
        self.timeout_s = timeout_s
        self._profile = tempfile.TemporaryDirectory(prefix="owmm-cdp-", ignore_cleanup_errors=True)
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # above 3 and 4, so that putting one end on 3 or 4 never closes the other
        to_browser_r, from_browser_w = (_above(to_browser_r), _above(from_browser_w))
        args = ["--headless=new", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe",
                f"--user-data-dir={self._profile.name}", "about:blank"]  # fmt: skip
        # bash (dash takes no fd above 9) puts the two pipe ends on the fds chromium reads (3) and writes (4)
        script = f'exec "$0" "$@" 3<&{to_browser_r} 4>&{from_browser_w} {to_browser_r}<&- {from_browser_w}>&-'
        self._proc = subprocess.Popen(
            ["bash", "-c", script, chromium, *args],
            pass_fds=(to_browser_r, from_browser_w),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own group: closing ends its helper processes too
        )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0
        self._session: str | None = None
        self._events: list[dict[str, Any]] = []  # what the browser told unasked, since the last page opened

    def __enter__(self) -> Chromium:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self._proc.pid, signal.SIGKILL)
        self._proc.wait()
        for fd in (self._to_browser, self._from_browser):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._profile.cleanup()

    def open(self, url: str) -> None:
        """Open `url` in a new page and attach to it; later commands go to that page."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self._session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.send("Page.enable", {})
        self._events.clear()
        self.send("Page.navigate", {"url": url})
        self._await_event("Page.loadEventFired")

    def _await_event(self, method: str) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not any(e.get("method") == method for e in self._events):
            self._events.append(self._read(deadline))

    def evaluate(self, expression: str, *, timeout_s: float | None = None) -> Any:
        """The value of `expression` in the page (a promise is awaited)."""
        result = self.send(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": True},
            timeout_s=timeout_s,
        )
        if "exceptionDetails" in result:
            raise CdpError(f"{expression!r} raised: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str) -> Any:
        """The value of `expression` once it is truthy in the page."""
        return self.evaluate(_AWAIT % expression)

    def screenshot(self, width: int = 1280, height: int = 1000) -> bytes:
        """The page as PNG, laid out `width` x `height` CSS pixels."""
        metrics = {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}
        self.send("Emulation.setDeviceMetricsOverride", metrics)
        return base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"])

    def send(self, method: str, params: dict[str, Any], *, timeout_s: float | None = None) -> dict[str, Any]:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params}
        if self._session is not None and not method.startswith("Target."):
            message["sessionId"] = self._session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            reply = self._read(deadline)
            if "method" in reply:
                self._events.append(reply)
            elif reply.get("id") == self._next_id:
                if "error" in reply:
                    raise CdpError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise CdpError("the browser did not answer in time")
            ready, _, _ = select.select([self._from_browser], [], [], left)
            if ready:
                chunk = os.read(self._from_browser, 1 << 16)
                if not chunk:
                    raise CdpError("the browser went away")
                self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        body: dict[str, Any] = json.loads(message)
        return body
