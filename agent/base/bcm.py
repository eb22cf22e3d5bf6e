"""A CAN frame that the kernel sends on a fixed period, and stops sending unless it is refreshed.

SocketCAN's broadcast manager (BCM, linux/can/bcm.h) runs the period on a kernel hrtimer, so the
frames keep their spacing however busy this process is (the GIL, torch, perception). Each refresh
sets the data and re-arms a count of `deadman / period` frames (TX_SETUP with SETTIMER, which keeps
the timer's phase); when the refreshes stop, the kernel sends that many more frames and then nothing:
a dead-man in the kernel. When the socket closes, with the process or not, the kernel deletes the
stream at once.

python-can's `send_periodic` has the same BCM task, but its `modify_data` does not re-arm the count
(the task runs out `duration` after its start, however often it is modified) and its `start` restarts
the timer, which sends a frame at once and shifts the phase on every refresh; hence this small wrapper.
"""

from __future__ import annotations

import errno
import math
import socket
import struct
from dataclasses import dataclass

# struct bcm_msg_head: opcode, flags, count, ival1 {tv_sec, tv_usec}, ival2 {...}, can_id, nframes,
# then the frames at 8-byte alignment (the C struct's native layout; `long` is 64-bit on the Jetson too).
BCM_MSG_HEAD = struct.Struct("@3I4l2I0q")
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame: can_id, len, pad, res0, len8_dlc, data[8]

TX_SETUP = 1
TX_DELETE = 2
TX_EXPIRED = 9
SETTIMER = 0x0001
STARTTIMER = 0x0002
TX_COUNTEVT = 0x0004


class BcmError(OSError):
    """The broadcast manager refused an operation; `errno` says why."""


@dataclass(frozen=True)
class BcmHead:
    opcode: int
    flags: int
    count: int
    can_id: int
    nframes: int


def _timeval(seconds: float) -> tuple[int, int]:
    whole = math.floor(seconds)
    return whole, round((seconds - whole) * 1e6)


def encode_tx_setup(can_id: int, data: bytes, *, flags: int, count: int, period_s: float) -> bytes:
    """TX_SETUP of one standard frame: `count` frames `period_s` apart (ival1), then none (ival2 = 0)."""
    if not 0 <= can_id <= 0x7FF:
        raise ValueError(f"can_id {can_id:#x}: expected an 11-bit identifier")
    if len(data) > 8:
        raise ValueError(f"{len(data)} data bytes: a classic CAN frame holds at most 8")
    sec, usec = _timeval(period_s)
    head = BCM_MSG_HEAD.pack(TX_SETUP, flags, count, sec, usec, 0, 0, can_id, 1)
    return head + CAN_FRAME.pack(can_id, len(data), bytes(data).ljust(8, b"\0"))


def encode_tx_delete(can_id: int) -> bytes:
    return BCM_MSG_HEAD.pack(TX_DELETE, 0, 0, 0, 0, 0, 0, can_id, 0)


def decode_head(message: bytes) -> BcmHead:
    """The header of a message the kernel sent to the BCM socket (e.g. TX_EXPIRED)."""
    if len(message) < BCM_MSG_HEAD.size:
        raise ValueError(f"BCM message of {len(message)} bytes: shorter than a {BCM_MSG_HEAD.size}-byte head")
    opcode, flags, count, _, _, _, _, can_id, nframes = BCM_MSG_HEAD.unpack_from(message)
    return BcmHead(opcode, flags, count, can_id, nframes)


def deadman_count(deadman_s: float, period_s: float) -> int:
    """Frames the kernel still sends after the last refresh: n = ceil(deadman / period), at least 1."""
    return max(1, math.ceil(deadman_s / period_s - 1e-9))


class KernelCyclicFrame:
    """One CAN ID streamed by the kernel every `period_s`, for `deadman_s` after each `refresh`.

    Not thread-safe: one caller (the driver's stream thread, under its send lock) refreshes it.
    """

    def __init__(self, channel: str, can_id: int, *, period_s: float, deadman_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s = {period_s!r}: expected a positive number")
        if not (math.isfinite(deadman_s) and deadman_s >= period_s):
            raise ValueError(f"deadman_s = {deadman_s!r}: expected at least the period ({period_s})")
        self.channel = channel
        self.can_id = can_id
        self.period_s = period_s
        self.count = deadman_count(deadman_s, period_s)
        self._socket: socket.socket | None = None
        self._running = False
        self.restarts = 0  # times the stream had run out (or never ran) and was started again

    def open(self) -> None:
        if self._socket is not None:
            return
        sock = socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_BCM)
        try:
            sock.connect((self.channel,))
            sock.setblocking(False)  # TX_EXPIRED notices are read without waiting
        except OSError:
            sock.close()
            raise
        self._socket = sock
        self._running = False

    def refresh(self, data: bytes) -> None:
        """Send `data` from the next period on, for `count` more periods (starting the timer if idle)."""
        sock = self._require_socket()
        if self._ran_out(sock):
            self._running = False
        flags = SETTIMER | TX_COUNTEVT
        if not self._running:
            flags |= STARTTIMER  # sends the first frame now and starts the period from here
            self.restarts += 1
        setup = encode_tx_setup(self.can_id, data, flags=flags, count=self.count, period_s=self.period_s)
        self._write(sock, setup)
        self._running = True

    def close(self) -> None:
        """Delete the stream (the kernel stops at once) and close the socket."""
        sock, self._socket = self._socket, None
        self._running = False
        if sock is None:
            return
        try:
            sock.send(encode_tx_delete(self.can_id))
        except OSError:
            pass  # closing the socket deletes every stream of it anyway
        finally:
            sock.close()

    def _require_socket(self) -> socket.socket:
        if self._socket is None:
            raise BcmError(errno.EBADF, f"BCM stream of {self.can_id:#05x} on {self.channel} is not open")
        return self._socket

    def _ran_out(self, sock: socket.socket) -> bool:
        """Drain the kernel's notices; True when a TX_EXPIRED says the count ran out since the last read."""
        expired = False
        while True:
            try:
                message = sock.recv(BCM_MSG_HEAD.size + CAN_FRAME.size)
            except (BlockingIOError, InterruptedError):
                return expired
            expired = expired or decode_head(message).opcode == TX_EXPIRED

    @staticmethod
    def _write(sock: socket.socket, message: bytes) -> None:
        try:
            sent = sock.send(message)
        except OSError as err:
            raise BcmError(err.errno, f"BCM TX_SETUP failed: {err.strerror}") from err
        if sent != len(message):
            raise BcmError(errno.EIO, f"BCM took {sent} of {len(message)} bytes")
