"""Sockets of the mock controller: command port 502, report ports 30001-30003, a JSON-lines control port.

Binds loopback only (`127.0.0.0/8`; tests pick 127.0.0.2, .3, ... so several mocks never clash). The
SDK hard-codes port 502, which is privileged: run as root (CI does), or grant the interpreter
`CAP_NET_BIND_SERVICE` (`setcap cap_net_bind_service=+ep $(readlink -f .venv/bin/python)`), or lower
`net.ipv4.ip_unprivileged_port_start`. The SDK's UDS shortcut (`/tmp/xarmcontroller_uds_<port>`) is
deliberately NOT used: a stale file there captures every SDK session on the machine, whatever IP it
asks for. The mock warns at start-up if it finds such a file.

Fault switches (also in-process via `MockServer.faults`): inject error/warn, drop (and refuse for a
while) the report or command sockets, stall the reports (sockets stay open, nothing is sent: what a
client sees when its report reader blocks), delay replies, malformed/truncated command replies and report
frames, current spikes. Control requests are one JSON object per line, e.g. `{"op": "status"}`.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import os
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from firmware_shims.xarm import protocol
from firmware_shims.xarm.controller import Controller
from firmware_shims.xarm.currents import DefaultCurrentModel, TorqueCurrentModel

log = logging.getLogger(__name__)

COMMAND_PORT = 502
REPORT_PORTS = {30001: "normal", 30002: "rich", 30003: "real"}
DEFAULT_CONTROL_PORT = 30010
PHYSICS_PERIOD_S = 0.01  # 100 Hz: the real-time report rate
SLOW_REPORT_EVERY = 20  # 30001/30002 at 5 Hz
MALFORMED_KINDS = ("truncated", "short_payload", "wrong_register", "invalid", "garbage", "no_reply")
REPORT_FAULT_KINDS = ("truncated", "bad_size")


def _now_ns() -> int:
    return time.monotonic_ns()


@dataclass
class Faults:
    """Switches the tests flip; guarded by `lock`."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    reply_delay_s: float = 0.0
    malformed_replies: list[tuple[str, int | None]] = field(default_factory=list)  # (kind, register or any)
    malformed_reports: list[str] = field(default_factory=list)  # consumed one per real frame
    refuse_command_until_ns: int = 0
    refuse_report_until_ns: int = 0
    stall_reports_until_ns: int = 0  # report sockets stay open and silent until then

    def next_malformed_reply(self, register: int) -> str | None:
        """The fault for this reply, consumed; None for a well-formed reply."""
        with self.lock:
            for i, (kind, only) in enumerate(self.malformed_replies):
                if only is None or only == register:
                    del self.malformed_replies[i]
                    return kind
            return None

    def clear(self) -> None:
        with self.lock:
            self.reply_delay_s = 0.0
            self.malformed_replies.clear()
            self.malformed_reports.clear()
            self.refuse_command_until_ns = 0
            self.refuse_report_until_ns = 0
            self.stall_reports_until_ns = 0

    def next_malformed_report(self) -> str | None:
        with self.lock:
            return self.malformed_reports.pop(0) if self.malformed_reports else None


class MockServer:
    """All listeners, the physics/report loop and the control socket of one mock controller."""

    def __init__(
        self,
        ip: str = "127.0.0.1",
        *,
        control_port: int = DEFAULT_CONTROL_PORT,
        controller: Controller | None = None,
        command_port: int = COMMAND_PORT,
        report_ports: dict[int, str] | None = None,
    ) -> None:
        if not ipaddress.ip_address(ip).is_loopback:
            raise ValueError(f"the mock binds loopback only, not {ip}")
        self.ip = ip
        self.control_port = control_port
        self.command_port = command_port
        self.report_ports = dict(REPORT_PORTS if report_ports is None else report_ports)
        self.controller = controller or Controller()
        self.faults = Faults()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: list[socket.socket] = []
        self._conn_lock = threading.Lock()
        self._command_conns: set[socket.socket] = set()
        self._report_conns: dict[str, set[socket.socket]] = {
            kind: set() for kind in self.report_ports.values()
        }

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> MockServer:
        for port in (self.command_port, *self.report_ports):
            stale = f"/tmp/xarmcontroller_uds_{port}"
            if os.path.exists(stale):
                log.warning(
                    "%s exists: SDK clients without forbid_uds=True will talk to it, not to us", stale
                )
        try:
            self._listen(self.command_port, self._serve_command)
            for port, kind in self.report_ports.items():
                self._listen(port, lambda conn, kind=kind: self._add_report_client(conn, kind))
            self._listen(self.control_port, self._serve_control)
        except OSError:
            self.stop()
            raise
        self._spawn("xarm-mock-physics", self._physics_loop)
        return self

    def stop(self) -> None:
        self._stop.set()
        for listener in self._listeners:
            with contextlib.suppress(OSError):
                listener.close()
        with self._conn_lock:
            conns = list(self._command_conns) + [c for cs in self._report_conns.values() for c in cs]
        for conn in conns:
            _close(conn)
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)

    def __enter__(self) -> MockServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _spawn(self, name: str, target: Callable[[], None]) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def _listen(self, port: int, on_accept: Callable[[socket.socket], None]) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((self.ip, port))
        sock.listen(8)
        sock.settimeout(0.2)
        self._listeners.append(sock)

        def accept_loop() -> None:
            while not self._stop.is_set():
                try:
                    conn, _ = sock.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                on_accept(conn)

        self._spawn(f"xarm-mock-accept-{port}", accept_loop)

    # ------------------------------------------------------------------ command port
    def _serve_command(self, conn: socket.socket) -> None:
        if _now_ns() < self.faults.refuse_command_until_ns:
            _close(conn)
            return
        with self._conn_lock:
            self._command_conns.add(conn)
        self._spawn("xarm-mock-command", lambda: self._command_loop(conn))

    def _chunks(self, conn: socket.socket) -> Iterator[bytes]:
        """Bytes from `conn` as they arrive, until the peer closes it or the server stops."""
        conn.settimeout(0.2)  # wake up now and then to notice a stop
        while not self._stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            if not chunk:
                return
            yield chunk

    def _command_loop(self, conn: socket.socket) -> None:
        buffer = b""
        try:
            for chunk in self._chunks(conn):
                requests, buffer = protocol.split_requests(buffer + chunk)
                for request in requests:
                    if request.protocol_id == protocol.HEARTBEAT_PROTOCOL:
                        continue
                    reply = self._reply(request)
                    if reply:
                        conn.sendall(reply)
        except OSError:
            return
        finally:
            with self._conn_lock:
                self._command_conns.discard(conn)
            _close(conn)

    def _reply(self, request: protocol.Request) -> bytes:
        status, payload = self.controller.handle(request, _now_ns())
        delay = self.faults.reply_delay_s
        if delay > 0.0:
            time.sleep(delay)
        kind = self.faults.next_malformed_reply(request.register)
        if kind is None:
            return protocol.encode_response(request, status, payload)
        log.info("malformed reply (%s) to register %d", kind, request.register)
        if kind == "truncated":  # header promises more bytes than ever arrive on this frame
            full = protocol.encode_response(request, status, payload + bytes(8))
            return full[: max(7, len(full) - 6)]
        if kind == "short_payload":  # consistent length field, payload cut short
            return protocol.encode_response(request, status, payload[: len(payload) // 2])
        if kind == "wrong_register":
            return protocol.encode_response(
                request._replace(register=(request.register + 1) & 0xFF), status, payload
            )
        if kind == "invalid":
            return protocol.encode_response(request, status | protocol.STATUS_INVALID, payload)
        if kind == "garbage":  # random-looking bytes with a wrong transaction id
            return struct.pack(">HHH", (request.transaction_id + 7) & 0xFFFF, 0x5A5A, 3) + b"\xde\xad\xbe"
        return b""  # no_reply

    # ------------------------------------------------------------------ report ports
    def _add_report_client(self, conn: socket.socket, kind: str) -> None:
        if _now_ns() < self.faults.refuse_report_until_ns:
            _close(conn)
            return
        conn.settimeout(0.5)
        with self._conn_lock:
            self._report_conns[kind].add(conn)

    def _physics_loop(self) -> None:
        tick = 0
        next_ns = _now_ns()
        period_ns = round(PHYSICS_PERIOD_S * 1e9)
        while not self._stop.is_set():
            now = _now_ns()
            self.controller.step(now)
            state = self.controller.report_state()
            self._broadcast("real", state, protocol.real_frame)
            if tick % SLOW_REPORT_EVERY == 0:
                self._broadcast("normal", state, protocol.normal_frame)
                self._broadcast("rich", state, protocol.rich_frame)
            tick += 1
            next_ns += period_ns
            wait = (next_ns - _now_ns()) * 1e-9
            if wait < -0.1:  # fell far behind (machine overloaded): resynchronise, do not burst
                next_ns = _now_ns()
            elif wait > 0.0:
                self._stop.wait(wait)

    def _broadcast(
        self, kind: str, state: protocol.ReportState, encode: Callable[[protocol.ReportState], bytes]
    ) -> None:
        conns = self._report_conns.get(kind)
        if not conns or _now_ns() < self.faults.stall_reports_until_ns:
            return
        frame = encode(state)
        if kind == "real":
            fault = self.faults.next_malformed_report()
            if fault == "truncated":
                frame = frame[: len(frame) // 2]
            elif fault == "bad_size":
                frame = struct.pack(">I", len(frame) + 40) + frame[4:] + bytes(40)
        with self._conn_lock:
            targets = list(conns)
        for conn in targets:
            try:
                conn.sendall(frame)
            except OSError:
                with self._conn_lock:
                    conns.discard(conn)
                _close(conn)

    # ------------------------------------------------------------------ faults
    def drop_command(self, refuse_s: float = 0.0) -> None:
        """Close every command connection; refuse new ones for `refuse_s`."""
        self.faults.refuse_command_until_ns = _now_ns() + round(refuse_s * 1e9)
        with self._conn_lock:
            conns = list(self._command_conns)
        for conn in conns:
            _close(conn)

    def drop_report(self, refuse_s: float = 0.0) -> None:
        """Close every report connection; refuse new ones for `refuse_s`."""
        self.faults.refuse_report_until_ns = _now_ns() + round(refuse_s * 1e9)
        with self._conn_lock:
            conns = [c for cs in self._report_conns.values() for c in cs]
            for cs in self._report_conns.values():
                cs.clear()
        for conn in conns:
            _close(conn)

    def inject_spike(self, joint: int, amps: float, duration_s: float) -> int:
        model = self.controller.current_model
        if not isinstance(model, DefaultCurrentModel):
            raise TypeError("spikes need the default current model")
        start = _now_ns()
        model.inject_spike(joint, amps, start, duration_s)
        return start

    # ------------------------------------------------------------------ control port
    def _serve_control(self, conn: socket.socket) -> None:
        self._spawn("xarm-mock-control", lambda: self._control_loop(conn))

    def _control_loop(self, conn: socket.socket) -> None:
        buffer = b""
        try:
            for chunk in self._chunks(conn):
                buffer += chunk
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    conn.sendall(json.dumps(self.control(line)).encode() + b"\n")
        except OSError:
            return
        finally:
            _close(conn)

    def control(self, line: bytes | str) -> dict[str, Any]:
        """Run one control request; never raises (errors come back as `{"ok": false}`)."""
        try:
            req = json.loads(line)
            op = req["op"]
            result: Any = None
            if op == "status":
                result = self.controller.snapshot()
            elif op == "inject_error":
                self.controller.inject_error(int(req["code"]))
            elif op == "inject_warn":
                self.controller.inject_warn(int(req["code"]))
            elif op == "drop_report":
                self.drop_report(float(req.get("refuse_s", 0.0)))
            elif op == "stall_reports":
                self.faults.stall_reports_until_ns = _now_ns() + round(float(req["seconds"]) * 1e9)
            elif op == "drop_command":
                self.drop_command(float(req.get("refuse_s", 0.0)))
            elif op == "delay_replies":
                self.faults.reply_delay_s = float(req["ms"]) * 1e-3
            elif op == "malform_replies":
                kind = req["kind"]
                if kind not in MALFORMED_KINDS:
                    raise ValueError(f"kind must be one of {MALFORMED_KINDS}")
                only = req.get("register")
                with self.faults.lock:
                    self.faults.malformed_replies.extend(
                        [(kind, None if only is None else int(only))] * int(req.get("count", 1))
                    )
            elif op == "malform_reports":
                kind = req["kind"]
                if kind not in REPORT_FAULT_KINDS:
                    raise ValueError(f"kind must be one of {REPORT_FAULT_KINDS}")
                with self.faults.lock:
                    self.faults.malformed_reports.extend([kind] * int(req.get("count", 1)))
            elif op == "spike":
                result = {
                    "start_ns": self.inject_spike(
                        int(req["joint"]), float(req["amps"]), float(req["duration_s"])
                    )
                }
            elif op == "set_torques":  # the harness feeds its simulated joint torques (TorqueCurrentModel)
                model = self.controller.current_model
                if not isinstance(model, TorqueCurrentModel):
                    raise TypeError("set_torques needs the mock started with --current-model torque")
                model.set_torques([float(t) for t in req["torques_nm"]])
            elif op == "command_log":
                result = self.controller.command_log(int(req.get("since_ns", 0)))
            elif op == "reset":  # back to power-on: faults off, no spike, no error, initial pose, disabled
                self.faults.clear()
                if isinstance(self.controller.current_model, DefaultCurrentModel):
                    self.controller.current_model.clear_spike()
                self.controller.reset()
            elif op == "now":
                result = _now_ns()
            else:
                raise ValueError(f"unknown op {op!r}")
        except (ValueError, KeyError, TypeError) as err:
            return {"ok": False, "error": f"{type(err).__name__}: {err}"}
        return {"ok": True, "result": result}


class ControlClient:
    """A client for the control port (tests, benchmarks, and the harness use it across processes)."""

    def __init__(self, ip: str, port: int = DEFAULT_CONTROL_PORT, timeout_s: float = 5.0) -> None:
        self._sock = socket.create_connection((ip, port), timeout=timeout_s)
        self._file = self._sock.makefile("rb")

    def call(self, op: str, **args: Any) -> Any:
        self._sock.sendall(json.dumps({"op": op, **args}).encode() + b"\n")
        reply = json.loads(self._file.readline())
        if not reply["ok"]:
            raise RuntimeError(reply["error"])
        return reply["result"]

    def close(self) -> None:
        self._file.close()
        self._sock.close()

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _close(conn: socket.socket) -> None:
    with contextlib.suppress(OSError):
        conn.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        conn.close()
