"""The emulator's control channel: JSON lines, one request and one reply per line.

Requests: {"cmd": "fault", "name": <FAULT_NAMES>, "value": ...}, {"cmd": "state"}, {"cmd": "reset"},
{"cmd": "quit"}. Replies: {"ok": true, ...} or {"ok": false, "error": "..."}. Served on the process's
stdin/stdout (`--control stdin`, what the tests use: pipes work inside User-Mode Linux) or on a loopback
TCP port (`--control-port N`).
"""

from __future__ import annotations

import json
import logging
import socket
import threading
from collections.abc import Callable
from typing import IO, Any

from firmware_shims.ranger.emulator import RangerEmulator

log = logging.getLogger(__name__)


def handle_request(emulator: RangerEmulator, request: Any, on_quit: Callable[[], None]) -> dict[str, Any]:
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        return {"ok": False, "error": 'expected an object with a string "cmd"'}
    cmd = request["cmd"]
    try:
        if cmd == "fault":
            emulator.set_fault(str(request.get("name")), request.get("value"))
            return {"ok": True}
        if cmd == "state":
            return {"ok": True, "state": emulator.snapshot()}
        if cmd == "reset":
            emulator.reset()
            return {"ok": True}
        if cmd == "quit":
            on_quit()
            return {"ok": True}
    except (ValueError, TypeError) as err:
        return {"ok": False, "error": str(err)}
    return {"ok": False, "error": f"unknown cmd {cmd!r}"}


def serve_lines(
    emulator: RangerEmulator, reader: IO[str], writer: IO[str], on_quit: Callable[[], None]
) -> None:
    """Answer requests from `reader` until EOF (EOF also quits: the controlling process is gone)."""
    for line in reader:
        if not line.strip():
            continue
        try:
            request = json.loads(line)
        except json.JSONDecodeError as err:
            reply: dict[str, Any] = {"ok": False, "error": f"not JSON: {err}"}
        else:
            reply = handle_request(emulator, request, on_quit)
        writer.write(json.dumps(reply) + "\n")
        writer.flush()
    on_quit()


def serve_tcp(emulator: RangerEmulator, port: int, on_quit: Callable[[], None]) -> tuple[socket.socket, int]:
    """Listen on 127.0.0.1:`port` (0 picks one); each connection gets its own line loop. Returns the port."""
    server = socket.create_server(("127.0.0.1", port))
    bound = server.getsockname()[1]

    def accept_loop() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            threading.Thread(target=serve_connection, args=(conn,), daemon=True, name="emu-control").start()

    def serve_connection(conn: socket.socket) -> None:
        # Separate reader and writer: a read/write text file drops its read-ahead on every write.
        with (
            conn,
            conn.makefile("r", encoding="utf-8") as reader,
            conn.makefile("w", encoding="utf-8") as writer,
        ):
            serve_lines(emulator, reader, writer, on_quit=lambda: None)

    threading.Thread(target=accept_loop, daemon=True, name="emu-control-accept").start()
    return server, bound
