"""`ConsoleServer`: the page, its server-sent events, its images and the stop control, on the standard
library's `ThreadingHTTPServer` in a daemon thread. Reads only the `ConsoleState` snapshot."""

from __future__ import annotations

import hmac
import json
import logging
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
import numpy.typing as npt

from agent.console.config import ConsoleConfig
from agent.console.page import PAGE
from agent.console.state import ConsoleState, Shot
from agent.console.view import result_json, shot_png, snapshot
from agent.errors import DeviceConnectionError
from agent.lifecycle import Lifecycle
from agent.loop.corrections import RewardCorrections
from agent.service.stop import request_stop

log = logging.getLogger(__name__)

TICK_S = 1.0  # a quiet stream still sends the device health this often
STOP_HEADER = "X-Owmm-Console"  # a form on another site cannot set it: the stop is not a cross-site POST
CORRECT_WAIT_S = 5.0  # how long a correction's request waits for the loop before it answers "queued"
MAX_BODY_BYTES = 1024
_STATUS = {"applied": HTTPStatus.OK, "queued": HTTPStatus.ACCEPTED, "refused": HTTPStatus.CONFLICT}
_JOIN_S = 2.0


class ConsoleServer(Lifecycle):
    """Serves `state` at `config.bind`:`config.port` (`address` is where it listens once open).
    `stop` is what the stop control calls: by default SIGTERM to this process; `corrections` is the
    mailbox "correct the last reward" posts to (the loop applies it; a new, unused one by default)."""

    def __init__(
        self,
        config: ConsoleConfig,
        state: ConsoleState,
        *,
        T_base_cam: npt.NDArray[np.float64] | None = None,
        stop: Callable[[], None] = request_stop,
        tick_s: float = TICK_S,
        corrections: RewardCorrections | None = None,
        correct_wait_s: float = CORRECT_WAIT_S,
    ) -> None:
        self.config = config
        self.state = state
        self.corrections = corrections or RewardCorrections()
        self.corrections.on_change = state.corrections_changed
        state.corrections = self.corrections
        self.correct_wait_s = correct_wait_s
        self.T_base_cam = T_base_cam
        self.stop = stop
        self.tick_s = tick_s
        self.closing = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._png_cache: dict[str, tuple[int, bytes]] = {}
        self._png_lock = threading.Lock()
        self._streams = 0
        self._streams_done = threading.Condition()

    @property
    def address(self) -> tuple[str, int]:
        self._require_open()
        assert self._httpd is not None
        host, port = self._httpd.server_address[:2]
        return str(host), int(port)

    def _open(self) -> None:
        self.closing.clear()
        try:
            httpd = ThreadingHTTPServer((self.config.bind, self.config.port), _handler(self))
        except OSError as err:
            raise DeviceConnectionError(
                f"console: cannot listen on {self.config.bind}:{self.config.port}: {err}"
            ) from err
        httpd.daemon_threads = True
        self._httpd = httpd
        self._thread = threading.Thread(
            target=httpd.serve_forever, kwargs={"poll_interval": 0.2}, name="owmm-console", daemon=True
        )
        self._thread.start()
        log.info("operator console on http://%s:%d/", *httpd.server_address[:2])

    def _close(self) -> None:
        self.closing.set()
        self.state.wake()  # each stream sends the last state (the stop reason) and ends
        with self._streams_done:
            self._streams_done.wait_for(lambda: self._streams == 0, _JOIN_S)
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None
        if self._thread is not None:
            self._thread.join(_JOIN_S)
            self._thread = None

    # ---- what the handler asks

    def authorised(self, query: dict[str, list[str]], header: str | None) -> bool:
        expected = self.config.token
        if not expected:
            return True
        given = query.get("token", [""])[0]
        if header is not None and header.startswith("Bearer "):
            given = header.removeprefix("Bearer ")
        return hmac.compare_digest(given.encode(), expected.encode())

    def png(self, name: str) -> bytes | None:
        with self.state.lock:
            shot: Shot | None = self.state.fields.start if name == "start" else self.state.fields.final
        if shot is None:
            return None
        with self._png_lock:
            cached = self._png_cache.get(name)
            if cached is not None and cached[0] == shot.frame.seq:
                return cached[1]
        data = shot_png(shot, self.T_base_cam)
        with self._png_lock:
            self._png_cache[name] = (shot.frame.seq, data)
        return data

    @property
    def streams(self) -> int:
        """How many pages are connected to the event stream now."""
        with self._streams_done:
            return self._streams

    def stream_started(self) -> None:
        with self._streams_done:
            self._streams += 1

    def stream_ended(self) -> None:
        with self._streams_done:
            self._streams -= 1
            self._streams_done.notify_all()


def _handler(server: ConsoleServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("console %s: " + format, self.client_address[0], *args)

        def _checked(self) -> tuple[str, dict[str, list[str]]] | None:
            url = urlsplit(self.path)
            query = parse_qs(url.query)
            if not server.authorised(query, self.headers.get("Authorization")):
                self._send(HTTPStatus.UNAUTHORIZED, b"a token is needed\n", "text/plain; charset=utf-8")
                return None
            return url.path, query

        def _send(self, status: HTTPStatus, body: bytes, content_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:
            checked = self._checked()
            if checked is None:
                return
            path, _ = checked
            if path == "/":
                self._send(HTTPStatus.OK, PAGE.encode(), "text/html; charset=utf-8")
            elif path == "/state":
                self._send(HTTPStatus.OK, json.dumps(snapshot(server.state)).encode(), "application/json")
            elif path == "/events":
                self._events()
            elif path in ("/image/start.png", "/image/final.png"):
                data = server.png(path.removeprefix("/image/").removesuffix(".png"))
                if data is None:
                    self._send(HTTPStatus.NOT_FOUND, b"no image yet\n", "text/plain; charset=utf-8")
                else:
                    self._send(HTTPStatus.OK, data, "image/png")
            else:
                self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain; charset=utf-8")

        def do_POST(self) -> None:
            checked = self._checked()
            if checked is None:
                return
            path, _ = checked
            if path == "/correct":
                self._correct()
            elif path != "/stop":
                self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain; charset=utf-8")
            elif self.headers.get(STOP_HEADER) != "stop":
                self._send(HTTPStatus.FORBIDDEN, f"{STOP_HEADER}: stop is needed\n".encode(), "text/plain")
            else:
                log.warning("console: the operator asked the robot to stop (%s)", self.client_address[0])
                server.stop()  # before the answer: 202 says the stop was requested
                self._send(HTTPStatus.ACCEPTED, b"stopping\n", "text/plain; charset=utf-8")

        def _correct(self) -> None:
            """`POST /correct` {"trial": <number from 1>, "reward": -1 | 0 | 1}; X-Owmm-Console: correct."""
            if self.headers.get(STOP_HEADER) != "correct":
                self._send(HTTPStatus.FORBIDDEN, f"{STOP_HEADER}: correct is needed\n".encode(), "text/plain")
                return
            try:
                length = int(self.headers.get("Content-Length", "0"))
                if not 0 < length <= MAX_BODY_BYTES:
                    raise ValueError(f"a body of 1 to {MAX_BODY_BYTES} bytes is needed")
                body = json.loads(self.rfile.read(length))
                trial, reward = body["trial"], body["reward"]
                if any(type(v) is not int for v in (trial, reward)) or trial < 1:
                    raise ValueError("trial (a number from 1) and reward (-1, 0 or 1) must be integers")
            except (ValueError, KeyError, TypeError) as err:
                self._send(HTTPStatus.BAD_REQUEST, f"{err}\n".encode(), "text/plain; charset=utf-8")
                return
            log.warning("console: the operator corrects trial %d's reward to %+d (%s)", trial, reward,
                        self.client_address[0])  # fmt: skip
            result = server.corrections.submit(trial - 1, reward, wait_s=server.correct_wait_s)
            self._send(_STATUS[result.status], json.dumps(result_json(result)).encode(), "application/json")

        def _events(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.send_header("Connection", "close")
            self.end_headers()
            self.close_connection = True
            server.stream_started()
            try:
                seen = -1
                while True:
                    closing = server.closing.is_set()
                    body = snapshot(server.state)
                    seen = body["version"]
                    self.wfile.write(b"data: " + json.dumps(body).encode() + b"\n\n")
                    self.wfile.flush()
                    if closing:
                        return
                    server.state.wait_changed(seen, server.tick_s)
            except (BrokenPipeError, ConnectionResetError):
                return  # the page went away
            finally:
                server.stream_ended()

    return Handler
